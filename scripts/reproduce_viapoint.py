"""Reproduce the via-point experiment (section IV, Figs. 6–8). Same as ``torchdmp-viapoint``.

python scripts/reproduce_viapoint.py --out runs/viapoint
"""

import sys

from torchdmp.tasks.reproduce_viapoint import main

if __name__ == "__main__":
    sys.exit(main())
