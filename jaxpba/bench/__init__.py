"""Benchmarks: ``python -m jaxpba.bench NAME [options]``.

Each benchmark is a module ``jaxpba.bench.NAME`` with ``main(argv) -> dict``; the
driver prints that dict as one JSON document on stdout (progress goes to stderr).
Use :func:`jaxpba.bench.common.report` to build the document.
"""
