import sys

from ahtbench.cli import main

sys.exit(main())
