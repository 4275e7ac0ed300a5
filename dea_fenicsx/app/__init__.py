"""The application: the command line (``cli``, its arguments in ``parser``) and what its
commands do: run folders (``run``: one run path for one or several electrodes, what differs
between them in ``designs``, a multi-start run's initial designs and best start in
``starts``; the several electrodes' files and pictures in ``electrodes``,
``electrode_pictures``), reports (``report``, ``render``, ``post``, ``mask``), sweeps
(``sweep``, ``sweep_electrodes``), benchmarks (``bench``), the solver options of the
commands that solve (``options``: ``--petsc``, ``--solver``), run locks, memory estimates,
interrupts, the sharp check that never loses a run (``sharpcheck``), the masks as they are
cut (``polylines``: clean polylines; ``maskcheck``: a mask DXF read back, checked and
solved; ``sharpsolve``: ``solve --sharp`` and ``solve --mask``) and the demos' plumbing.

Imports: anything below (``optim``, ``cases``, ``state``, ``levelset``, ``linalg``,
``config``, ``base``); nothing imports the application. The modules are imported on their
own (no re-exports): the command line loads DOLFINx only for the commands that need it.
"""
