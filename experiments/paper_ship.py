"""The paper's container-ship experiment (Figs 1-6, convergence, results table).

A thin wrapper of ``torchplan paper``; every option of the command works here:

    OMP_NUM_THREADS=1 python experiments/paper_ship.py [--out results/paper] [--variant son-nomoto]
"""
import os
import sys

sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))

from torchplan.cli import main  # noqa: E402

if __name__ == "__main__":
    sys.exit(main(["paper", *sys.argv[1:]]))
