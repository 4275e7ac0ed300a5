"""Plumbing that every layer may use: logging and output hygiene (``logs``), atomic file
writes (``checkpoint``), a bracketed root finder (``roots``).

Imports: the standard library, numpy and ``dea_fenicsx.__version__`` only.
"""
