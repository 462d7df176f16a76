"""The tissue-retraction study (docs/retraction.md), a package run from the repository root:
``python -m examples.retraction.train --help``, ``python -m examples.retraction.reproduce --quick``."""
