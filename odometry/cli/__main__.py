"""`python -m odometry.cli COMMAND ...` (as `odometry COMMAND ...`)."""
import sys

from odometry.cli import main

sys.exit(main())
