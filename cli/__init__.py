"""The ``nnverify`` command line: a thin click layer over :func:`nnverify.check`."""
