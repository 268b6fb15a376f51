"""iocgym studio: a local web app to draw a symbol and watch the robot write it (thesis 5.6.4),
and to run the thesis's Turing-like human-likeness study with its statistics (4.7.2.2).

- :mod:`iocgym.studio.app`: the WSGI app (Flask) and :func:`~iocgym.studio.app.serve` (waitress);
- :mod:`iocgym.studio.backends`: Draw backends (strokes -> motion -> executed drawing);
- :mod:`iocgym.studio.study`: study design, stimuli, randomization;
- :mod:`iocgym.studio.db`: SQLite storage (WAL, one transaction per answer);
- :mod:`iocgym.studio.analysis`: TOST equivalence, t-tests, Pearson correlation, Fig. 4.17.

Command line: ``iocgym serve`` and ``iocgym study analyze DB``.
"""
