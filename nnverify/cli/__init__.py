"""The ``nnverify`` command line: a thin layer over the library (see :mod:`nnverify.cli.main`)."""
