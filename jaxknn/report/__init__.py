"""Rendering: rich tables and progress bars (``tables``), matplotlib figures (``figures``), the
``--plots`` folders (``plots``) and JSON (``json_file``). Nothing here computes a metric."""
