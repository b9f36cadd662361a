"""Fit the airframe's masses and dimensions to a table of formation inertias (offline).

The tool is ``foldquad airframe fit`` (``foldquad/cli.py`` on ``foldquad/airframe_fit.py``:
``fit_airframe``: a multi-start least-squares fit of the point-mass + rod model's inertia
to the table, total mass kept); this script only forwards its options to it, so that the
airframe fit sits beside the other tools and there is one implementation of it.

    .venv/bin/python tools/fit_airframe.py --fix mass_arm_kg=0.02
    .venv/bin/python tools/fit_airframe.py --table my_cad.csv --out configs/airframes/mine.yaml

``--table FILE.csv`` has the columns ``name,theta1_deg,theta2_deg,theta3_deg,theta4_deg,
ixx_kgm2,iyy_kgm2,izz_kgm2`` (default: the formations of ``--config``); ``--fix NAME=VALUE``
holds a parameter; ``--out`` writes the fitted YAML (default: print it). It prints the
relative error of every diagonal entry and the largest.

Exit codes: 0 fitted; 2 bad command line or table/config file (one line naming the file,
key and value).
"""

from __future__ import annotations

import sys

from foldquad.cli import main as foldquad_main


def main(argv=None) -> int:
    args = sys.argv[1:] if argv is None else list(argv)
    if any(a in ("-h", "--help") for a in args):
        print(__doc__)
    return foldquad_main(["airframe", "fit", *args])


if __name__ == "__main__":
    sys.exit(main())
