"""`python -m runtime`: the project's command (simulate, sweep); see `python -m runtime --help`."""
import sys

from runtime.analysis.cli import main

sys.exit(main())
