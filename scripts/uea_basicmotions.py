#!/usr/bin/env python3
"""aeon's side of the UEA BasicMotions comparison (scripts/uea_compare.sh runs it).

Copies BasicMotions_TRAIN.ts and BasicMotions_TEST.ts out of the installed aeon package
(aeon/datasets/data/BasicMotions/, shipped with aeon, so nothing is downloaded) into the
directory given as argument, trains aeon 1.6's TimeSeriesForestClassifier(n_estimators=500,
random_state=0) and MiniRocketClassifier(random_state=0) on TRAIN, tests on TEST, and prints
{"tsf": {"accuracy", "fit_s", "predict_s"}, "minirocket": {...}} on one line.

Usage: python uea_basicmotions.py DIR [PROBLEM]

PROBLEM (default BasicMotions) may name any equal-length classification problem shipped in
aeon/datasets/data (ArrowHead, GunPoint, ItalyPowerDemand, OSULeaf, ...), for a harder check
than BasicMotions, on which every method scores 100 %, or one whose PROBLEM_TRAIN.ts and
PROBLEM_TEST.ts are already in DIR (scripts/sim_compare.sh: simulated divers).
"""

import json
import shutil
import sys
import time
from pathlib import Path


def main() -> int:
    if len(sys.argv) not in (2, 3):
        print(__doc__, file=sys.stderr)
        return 2
    out = Path(sys.argv[1])
    problem = sys.argv[2] if len(sys.argv) == 3 else "BasicMotions"
    out.mkdir(parents=True, exist_ok=True)

    import aeon
    from aeon.classification.convolution_based import MiniRocketClassifier
    from aeon.classification.interval_based import TimeSeriesForestClassifier
    from aeon.datasets import load_from_ts_file

    # A problem already in DIR (the simulated split `diverwatch bench --export-ts` writes) is
    # used as it is; the others are copied out of the aeon package.
    source = Path(aeon.__file__).parent / "datasets" / "data" / problem
    for part in ("TRAIN", "TEST"):
        if not (out / f"{problem}_{part}.ts").exists():
            shutil.copyfile(source / f"{problem}_{part}.ts", out / f"{problem}_{part}.ts")
    x_train, y_train = load_from_ts_file(str(out / f"{problem}_TRAIN.ts"))
    x_test, y_test = load_from_ts_file(str(out / f"{problem}_TEST.ts"))

    def run(model):
        start = time.perf_counter()
        model.fit(x_train, y_train)
        fit_s = time.perf_counter() - start
        start = time.perf_counter()
        predicted = model.predict(x_test)
        predict_s = time.perf_counter() - start
        accuracy = float((predicted == y_test).mean())
        return {"accuracy": accuracy, "fit_s": fit_s, "predict_s": predict_s}

    # numba compiles on first use: a throw-away fit keeps compile time out of the timings.
    TimeSeriesForestClassifier(n_estimators=2, random_state=0).fit(x_train, y_train).predict(x_test)
    MiniRocketClassifier(n_kernels=84, random_state=0).fit(x_train, y_train).predict(x_test)

    result = {
        "tsf": run(TimeSeriesForestClassifier(n_estimators=500, random_state=0)),
        "minirocket": run(MiniRocketClassifier(random_state=0)),
        "problem": problem,
        "aeon_version": aeon.__version__,
    }
    print(json.dumps(result))
    return 0


if __name__ == "__main__":
    sys.exit(main())
