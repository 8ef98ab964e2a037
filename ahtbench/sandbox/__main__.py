"""``python -m ahtbench.sandbox CONFIG``: the submission process (see `ahtbench.sandbox.child`)."""

import sys

from ahtbench.sandbox.child import main

main(sys.argv[1:])
