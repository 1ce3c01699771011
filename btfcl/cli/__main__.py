"""``python -m btfcl.cli``: the ``btfcl`` command."""

from btfcl.cli import main

main()
