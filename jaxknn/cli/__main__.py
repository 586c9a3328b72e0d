"""``python -m jaxknn.cli``: the ``jaxknn`` command (as bench/gpu.py runs it)."""

from jaxknn.cli import main

raise SystemExit(main())
