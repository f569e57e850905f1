"""Vulpi-layout folders built in tmp_path from the real runs in ../shared/data/vulpi_husky:
good runs copied, and unusable ones made from them (a spin on the spot, a too-short run, a
corrupt file). The real data are only read."""

from __future__ import annotations

import shutil
from pathlib import Path

import pandas as pd

GOOD = {"CONCRETE": (1, 2), "PLOUGHED": (1, 2)}
"""Real runs copied as they are (class -> run numbers), about 60 patches per class."""


def copy_run(src: Path, dst: Path, n: int, as_n: int | None = None) -> None:
    dst.mkdir(parents=True, exist_ok=True)
    m = as_n if as_n is not None else n
    shutil.copyfile(src / f"imu_{n}.csv", dst / f"imu_{m}.csv")
    shutil.copyfile(src / f"pro_{n}.csv", dst / f"pro_{m}.csv")


def spin_run(src: Path, dst: Path, n: int, as_n: int) -> None:
    """Run ``n`` turned into a spin on the spot: the left side runs backwards at the mean
    speed, the right side forwards (no travel), the left current changes sign with it."""
    copy_run(src, dst, n, as_n)
    pro = pd.read_csv(src / f"pro_{n}.csv")
    v = (pro["velL"] + pro["velR"]) / 2
    pro["velL"], pro["velR"], pro["curL"] = -v, v, -pro["curL"]
    pro.to_csv(dst / f"pro_{as_n}.csv", index=False)


def short_run(src: Path, dst: Path, n: int, as_n: int, seconds: float = 1.2) -> None:
    """The first ``seconds`` of run ``n`` (less than one patch of travel, less than a time
    window)."""
    dst.mkdir(parents=True, exist_ok=True)
    for kind in ("imu", "pro"):
        df = pd.read_csv(src / f"{kind}_{n}.csv")
        df[df["time"] < df["time"].iloc[0] + seconds].to_csv(
            dst / f"{kind}_{as_n}.csv", index=False
        )


def corrupt_run(src: Path, dst: Path, n: int, as_n: int) -> None:
    """Run ``n`` with its wheel file overwritten by binary garbage after the first lines."""
    copy_run(src, dst, n, as_n)
    head = (src / f"pro_{n}.csv").read_bytes()[:200]
    (dst / f"pro_{as_n}.csv").write_bytes(head + bytes(range(128, 256)) * 8)


def build(data_root: Path, root: Path) -> dict[str, str]:
    """Good runs of two classes and, in PLOUGHED, run 7 spinning on the spot, run 8 too short
    and run 9 corrupt. Returns the unusable runs' names -> what was done to them."""
    vulpi = data_root / "vulpi_husky"
    for cls, ns in GOOD.items():
        for n in ns:
            copy_run(vulpi / cls, root / cls, n)
    p = root / "PLOUGHED"
    spin_run(vulpi / "PLOUGHED", p, 3, 7)
    short_run(vulpi / "PLOUGHED", p, 4, 8)
    corrupt_run(vulpi / "PLOUGHED", p, 5, 9)
    return {"PLOUGHED/7": "spin", "PLOUGHED/8": "short", "PLOUGHED/9": "corrupt"}
