"""`python -m adapt.cli ...`: the `mvss` command without the installed console script."""
import sys

from adapt.cli import main

sys.exit(main())
