"""dea-fenicsx: electrode design of dielectric elastomer actuators by level-set optimisation."""

__version__ = "0.1.0"
