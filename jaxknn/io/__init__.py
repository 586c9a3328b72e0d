"""The I/O layer: every file format's reader and writer, and the checks on a command's paths.

``dataset`` (``jaxknn.swarm/1``), ``model_file`` (``jaxknn.model/1``), ``history_cache`` (the
robot-major copy of a history kept for fast reading) and ``guard`` (inputs never overwritten).
The only layer that imports h5py.
"""
