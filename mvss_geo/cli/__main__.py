"""`python -m mvss_geo.cli COMMAND ...` (as `mvss COMMAND ...`; the form torchrun's -m launches)."""
import sys

from mvss_geo.cli import main

sys.exit(main())
