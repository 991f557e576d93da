"""The checked-in bindings are what scripts/gen_proto.sh makes of proto/ today.

Regenerates into ``tmp_path`` with the installed ``grpc_tools.protoc`` and compares file by
file, so the schema and the code cannot drift: edit a .proto without running the script (or
hand-edit a generated file) and this fails, naming the file.
"""

from __future__ import annotations

import os
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]
SCRIPT = ROOT / "scripts" / "gen_proto.sh"
PB = ROOT / "src" / "busenergy" / "wire" / "_pb"
PROTO = ROOT / "proto" / "busenergy" / "v1"


def generate(out: Path) -> None:
    bash = shutil.which("bash")
    if bash is None:
        pytest.skip("bash is needed to run scripts/gen_proto.sh")
    env = {**os.environ, "PYTHON": sys.executable}
    done = subprocess.run(
        [bash, str(SCRIPT), str(out)], env=env, capture_output=True, text=True, check=False
    )
    assert done.returncode == 0, f"scripts/gen_proto.sh failed:\n{done.stderr}"


def test_checked_in_bindings_match_a_fresh_generation(tmp_path: Path) -> None:
    generate(tmp_path)
    fresh = sorted(p.name for p in tmp_path.glob("*_pb2.py*"))
    checked_in = sorted(p.name for p in PB.glob("*_pb2.py*"))
    assert fresh == checked_in, "run scripts/gen_proto.sh: generated files differ in name"
    stale = [
        name
        for name in fresh
        if (tmp_path / name).read_text(encoding="utf-8") != (PB / name).read_text(encoding="utf-8")
    ]
    assert not stale, f"stale bindings {stale}: run scripts/gen_proto.sh and commit the result"


def test_every_proto_file_has_bindings() -> None:
    protos = sorted(p.stem for p in PROTO.glob("*.proto"))
    assert protos == ["gtfs_rt_ext", "prediction", "telemetry"]
    assert sorted(p.name.removesuffix("_pb2.py") for p in PB.glob("*_pb2.py")) == protos


def test_a_changed_schema_is_detected(tmp_path: Path) -> None:
    # the comparison above can fail: a schema edit changes the generated code
    proto = tmp_path / "proto"
    shutil.copytree(ROOT / "proto", proto)
    scripts = tmp_path / "scripts"
    scripts.mkdir()
    shutil.copy(SCRIPT, scripts / "gen_proto.sh")
    tel = proto / "busenergy" / "v1" / "telemetry.proto"
    tel.write_text(
        tel.read_text(encoding="utf-8").replace("Channel soc = 21;", "Channel soc = 22;"),
        encoding="utf-8",
    )
    out = tmp_path / "out"
    bash = shutil.which("bash")
    if bash is None:
        pytest.skip("bash is needed to run scripts/gen_proto.sh")
    env = {**os.environ, "PYTHON": sys.executable}
    subprocess.run([bash, str(scripts / "gen_proto.sh"), str(out)], env=env, check=True)
    assert (out / "telemetry_pb2.py").read_text(encoding="utf-8") != (
        PB / "telemetry_pb2.py"
    ).read_text(encoding="utf-8")
    assert (out / "prediction_pb2.py").read_text(encoding="utf-8") == (
        PB / "prediction_pb2.py"
    ).read_text(encoding="utf-8")
