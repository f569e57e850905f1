"""Property-based fuzzing of the text readers: random mutations of a valid proprio CSV pair,
TUM and KITTI trajectory, and YAML config give a valid result or a FurrowError, never another
exception. Example counts are bounded (``max_examples``, 60 each; ``FURROW_FUZZ_EXAMPLES``
raises it) so the module runs in seconds."""

from __future__ import annotations

import os
import tempfile
from pathlib import Path

from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from furrow.config import FurrowConfig, dump_config, load_config
from furrow.errors import FurrowError
from furrow.io.proprio_csv import read_proprio_pair
from furrow.io.trajectory import read_kitti_trajectory, read_tum

FUZZ = settings(
    max_examples=int(os.environ.get("FURROW_FUZZ_EXAMPLES", "60")),  # more to hunt locally
    deadline=None,
    suppress_health_check=[HealthCheck.too_slow, HealthCheck.function_scoped_fixture],
)

IMU_CSV = "time,wx,wy,wz,ax,ay,az\n" + "".join(
    f"{0.02 * i:.2f},0.01,-0.02,0.003,0.1,-0.2,9.81\n" for i in range(30)
)
PRO_CSV = "time,velL,velR,curL,curR\n" + "".join(
    f"{0.0667 * i:.4f},0.5,0.51,5.2,5.1\n" for i in range(10)
)
TUM = "".join(f"{1.0 + 0.1 * i:.1f} {0.5 * i} 0 0 0 0 0 1\n" for i in range(8))
KITTI = "".join(f"1 0 0 {0.5 * i} 0 1 0 0 0 0 1 0\n" for i in range(8))
YAML = dump_config(FurrowConfig())

JUNK = st.sampled_from(
    ["", ",", " ", "\n", "nan", "inf", "-", "1e999", "x", "\x00", "\xff", "é", "#", ":", "[", "{",
     "- ", "  ", "\t", "0", "-1", "1,2", '"', "'"]
)  # fmt: skip


@st.composite
def mutated(draw, text: str) -> bytes:
    """``text`` with a few random edits: replace, insert or delete a span, duplicate or drop a
    line, truncate, or raw bytes."""
    s = text
    for _ in range(draw(st.integers(1, 4))):
        op = draw(st.sampled_from(["replace", "insert", "delete", "dup", "drop", "cut"]))
        i = draw(st.integers(0, max(len(s) - 1, 0)))
        j = min(len(s), i + draw(st.integers(0, 12)))
        if op == "replace":
            s = s[:i] + draw(JUNK) + s[j:]
        elif op == "insert":
            s = s[:i] + draw(JUNK) + s[i:]
        elif op == "delete":
            s = s[:i] + s[j:]
        elif op in ("dup", "drop"):
            lines = s.splitlines(keepends=True)
            if lines:
                k = draw(st.integers(0, len(lines) - 1))
                lines[k : k + 1] = [lines[k]] * (2 if op == "dup" else 0)
                s = "".join(lines)
        else:
            s = s[:i]
    data = s.encode("utf-8", "surrogatepass")
    if draw(st.booleans()) and data:
        k = draw(st.integers(0, len(data) - 1))
        data = data[:k] + draw(st.binary(min_size=1, max_size=4)) + data[k + 1 :]
    return data


def _write(folder: Path, name: str, data: bytes) -> Path:
    p = folder / name
    p.write_bytes(data)
    return p


@FUZZ
@given(imu=mutated(IMU_CSV), pro=mutated(PRO_CSV), which=st.sampled_from(["imu", "pro", "both"]))
def test_proprio_csv_reader(imu, pro, which):
    with tempfile.TemporaryDirectory() as d:
        folder = Path(d)
        i = _write(folder, "imu_1.csv", imu if which != "pro" else IMU_CSV.encode())
        p = _write(folder, "pro_1.csv", pro if which != "imu" else PRO_CSV.encode())
        try:
            run = read_proprio_pair(i, p, 0.165, "X/1", "X")
        except FurrowError:
            return
        assert len(run.imu) >= 1 and len(run.wheels) >= 1


@FUZZ
@given(data=mutated(TUM))
def test_tum_reader(data):
    with tempfile.TemporaryDirectory() as d:
        try:
            traj = read_tum(_write(Path(d), "t.txt", data))
        except FurrowError:
            return
        assert len(traj.t_ns) >= 1


@FUZZ
@given(data=mutated(KITTI))
def test_kitti_trajectory_reader(data):
    with tempfile.TemporaryDirectory() as d:
        try:
            traj = read_kitti_trajectory(_write(Path(d), "poses.txt", data))
        except FurrowError:
            return
        assert len(traj.t_ns) >= 1


@FUZZ
@given(data=mutated(YAML))
def test_yaml_config_reader(data):
    with tempfile.TemporaryDirectory() as d:
        try:
            cfg = load_config(_write(Path(d), "furrow.yaml", data))
        except FurrowError:
            return
        assert isinstance(cfg, FurrowConfig)
