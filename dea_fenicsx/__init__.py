"""dea-fenicsx: electrode design of dielectric elastomer actuators by level-set optimisation."""

# VTK's PyPI wheels are built with the pre-C++11 libstdc++ string ABI. If DOLFINx's libraries
# load first, their std::regex instantiations interpose VTK's and pyvista aborts in
# std::bad_alloc when it formats text; loading VTK's core first keeps its own.
try:
    import vtkmodules.vtkCommonCore  # noqa: F401
except ImportError:  # rendering is optional
    pass

__version__ = "0.1.0"
