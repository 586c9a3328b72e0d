"""Rendering: rich tables and progress bars (``tables``), matplotlib figures (``figures``), the
``--plots`` folders (``plots``), JSON (``json_file``) and the one-line errors and warnings
(``messages``). Nothing here computes a metric."""
