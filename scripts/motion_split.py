#!/usr/bin/env python
"""The training / test split of the shared motion data by whole takes, per motion family (docs/model_card.md).

    python scripts/motion_split.py ../shared/data --out split/

writes one list of motion files per part (`cmu_train.txt`, `cmu_test.txt`, `extra_train.txt`, `hdm05_test.txt`,
`daz_test.txt`, `amc_test.txt`, and `full_train.txt` = CMU + extra training takes), one path per line, for
`cmu-occlu generate --motions $(cat split/full_train.txt)`. A take is on one side only; the held-out takes are:

* CMU BVH (cgspeed and cmu-iclone): the 11 takes the base model was tested on (walks, ballet, swordplay, washing,
  playground);
* DAZ-retargeted CMU: salsa 15 and 30 (the two partners of one duet, so neither partner's half of it is trained on)
  and martial 10;
* CMU ASF/AMC: zombie and charleston2 (charleston1 is the same dancer and session);
* HDM05: the whole `test/` folder, actors mm and tr (the training folder holds actors bd, bk and dg), so no test
  actor is seen in training. Actor mm is also the subject of the real capture
  `c3d/mocaprecovery/HDM_mm_01-02_03_120.c3d`, which therefore stays unseen too.

A folder of the layout missing is an error naming it.
"""
from __future__ import annotations

import argparse
import sys
from pathlib import Path

CMU_TEST = {"131_03", "007_10", "007_11", "007_12", "005_18", "005_19", "005_20", "002_09", "002_10", "001_14",
            "npybvh_example_cmu_unknown_trial"}
SALSA_TEST, MARTIAL_TEST, AMC_TEST = {"15", "30"}, {"10"}, {"zombie", "charleston2"}


def _stem(p: Path) -> str:
    return p.name.split(".")[0]


def _glob(root: Path, rel: str, pattern: str) -> list[Path]:
    folder = root / rel
    if not folder.is_dir():
        print(f"error: {folder}: folder not found (is {root} the shared data folder?)", file=sys.stderr)
        sys.exit(2)
    return sorted(folder.glob(pattern))


def split(root: Path) -> dict[str, list[Path]]:
    cmu = sorted(_glob(root, "bvh/cmu", "*.bvh") + _glob(root, "bvh/cmu-iclone", "*.bvh"), key=str)  # as strings
    salsa = _glob(root, "motion-extra/cmu-acrnn-daz/salsa", "*.bvh.gz")
    martial = _glob(root, "motion-extra/cmu-acrnn-daz/martial", "*.bvh.gz")
    amc = sorted(_glob(root, "motion-extra/cmu-gsimchoni-amc", "*.amc.gz")
                 + _glob(root, "motion-extra/cmu-fairmotion-amc", "*.amc.gz"), key=str)
    hdm_train = _glob(root, "motion-extra/hdm05-jointlearning/train", "*/*.amc.gz")
    hdm_test = _glob(root, "motion-extra/hdm05-jointlearning/test", "*/*.amc.gz")
    out = {
        "cmu_train": [p for p in cmu if _stem(p) not in CMU_TEST],
        "cmu_test": [p for p in cmu if _stem(p) in CMU_TEST],
        "extra_train": ([p for p in salsa if _stem(p) not in SALSA_TEST]
                        + [p for p in martial if _stem(p) not in MARTIAL_TEST]
                        + [p for p in amc if _stem(p) not in AMC_TEST] + hdm_train),
        "hdm05_test": hdm_test,
        "daz_test": [p for p in salsa if _stem(p) in SALSA_TEST] + [p for p in martial if _stem(p) in MARTIAL_TEST],
        "amc_test": [p for p in amc if _stem(p) in AMC_TEST],
    }
    out["full_train"] = out["cmu_train"] + out["extra_train"]
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("data", type=Path, help="the shared data folder (holds bvh/ and motion-extra/)")
    ap.add_argument("--out", type=Path, required=True, help="folder for the lists")
    a = ap.parse_args()
    parts = split(a.data)
    a.out.mkdir(parents=True, exist_ok=True)
    for name, files in parts.items():
        (a.out / f"{name}.txt").write_text("".join(f"{p}\n" for p in files))
        print(f"{name:12s} {len(files):4d} files -> {a.out / (name + '.txt')}")


if __name__ == "__main__":
    main()
