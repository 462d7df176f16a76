"""``python -m nnverify ...`` is the ``nnverify`` command."""

from nnverify.cli.main import main

main()
