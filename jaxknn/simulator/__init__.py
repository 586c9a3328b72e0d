"""The MOONS controller (ground truth of jaxknn), in layers; the front is ``controller``.

``constants`` (the controller's constants and typed options), ``context`` (the fixed part of
a run, the synchronous state, the robots' points, the result), ``rules`` (the rules both update
orders apply), ``synchronous`` (``controller_step``: every robot reads step ``t`` of all
flags), ``sequential`` (the original's order: robots one by one in layout order, every flag of
the priority layer changed in place; the default), ``native`` (a C++ port of the sequential
order), ``datasets`` (random targets and ``simulate_to_file``).  ``controller`` re-exports
the public names and holds ``simulate_batch`` and the readings.
"""
