"""``python -m genfilter.cli``: the ``genfilter`` command."""
import sys

from . import main

sys.exit(main())
