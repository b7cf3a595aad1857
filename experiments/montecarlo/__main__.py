"""python -m experiments.montecarlo ... (the same as python run.py montecarlo ...)."""

import sys

from experiments.montecarlo.cli import main

sys.exit(main())
