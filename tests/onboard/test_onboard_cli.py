"""``busenergy onboard``: runs end to end on a CSV and a CAN log; bad input is one line, exit 2."""

from __future__ import annotations

import can
from typer.testing import CliRunner

from busenergy.cli import app
from busenergy.onboard import MemoryUplink, encode_samples_to_can
from busenergy.onboard.cli import run_onboard
from busenergy.routes import write_routes
from busenergy.telemetry import write_telemetry
from busenergy.wire.telemetry import decode_batch
from tests.synth import route_set

runner = CliRunner()


def test_forward_a_csv(short_day, tmp_path):
    csv = write_telemetry(short_day.iloc[:600], tmp_path / "t.csv")
    queue = tmp_path / "q.sqlite"
    result = runner.invoke(
        app,
        ["onboard", "--csv", str(csv), "--to", "memory://", "--mode", "forward"]
        + ["--queue", str(queue), "--speed", "0"],
    )
    assert result.exit_code == 0, result.output
    assert "600 samples" in result.output and "60 sent" in result.output


def test_engine_mode_on_a_can_log(short_day, short_samples, tmp_path):
    log = tmp_path / "bus.asc"
    with can.Logger(str(log)) as logger:
        for f in encode_samples_to_can(short_samples):
            logger.on_message_received(f)
    routes = tmp_path / "routes.toml"
    write_routes(route_set(1500.0), routes)
    uplinks: list[MemoryUplink] = []

    def factory(url: str) -> MemoryUplink:
        assert url == "nats://bus.example:4222"
        uplinks.append(MemoryUplink())
        return uplinks[-1]

    counters = run_onboard(
        "nats://bus.example:4222",
        vehicle_id="bus1",
        routes=routes,
        store=str(tmp_path / "local.sqlite"),
        can_arg=str(log),
        queue=tmp_path / "q.sqlite",
        speed=0.0,
        uplink_factory=factory,
    )
    # no profile in the new local store: the engine records the trips (learning) and
    # sends trip events; predictions need a profile (prior or built)
    assert counters.samples == len(short_samples)
    assert counters.trips == 2
    assert len(uplinks[0].of_kind("trips")) == 2


def test_forward_a_can_log_with_gps(short_samples, tmp_path):
    from busenergy.onboard.gps import format_rmc

    log = tmp_path / "bus.blf"
    with can.Logger(str(log)) as logger:
        for f in encode_samples_to_can(short_samples[:200]):
            logger.on_message_received(f)
    nmea = tmp_path / "gps.nmea"
    nmea.write_text(
        "\n".join(
            format_rmc(s.time, s.lat, s.lon, s.speed, s.heading) for s in short_samples[:200:10]
        )
        + "\n"
    )
    up = MemoryUplink()
    c = run_onboard(
        "memory://",
        vehicle_id="bus1",
        mode="forward",
        can_arg=str(log),
        gps=str(nmea),
        queue=tmp_path / "q.sqlite",
        speed=0.0,
        uplink_factory=lambda url: up,
    )
    assert c.samples == 200 and c.sent == 20
    batch = decode_batch(up.of_kind("telemetry")[0])
    assert batch.vehicle_id == "bus1" and len(batch.samples) == 10


def test_bad_input_is_one_line_and_status_2(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)  # default --queue and --store land here, if anywhere
    cases = [
        (["--to", "memory://", "--mode", "forward"], "no telemetry source"),
        (["--to", "memory://", "--can", "x.asc"], "engine mode needs --routes"),
        (
            ["--to", "http://h:1", "--routes", "r.toml", "--can", "x.asc"],
            "HTTP API does not take",
        ),
        (["--to", "memory://", "--mode", "relay"], "unknown --mode 'relay'"),
        (
            [
                "--to",
                "memory://",
                "--mode",
                "forward",
                "--vehicle-id",
                "b",
                "--can",
                str(tmp_path / "missing.asc"),
                "--can-interface",
                "log",
            ],
            "does not exist",
        ),
    ]
    for args, message in cases:
        result = runner.invoke(app, ["onboard", *args])
        assert result.exit_code == 2, (args, result.output)
        lines = [line for line in result.output.splitlines() if line.strip()]
        assert len(lines) == 1 and lines[0].startswith("busenergy: error: "), result.output
        assert message in lines[0], lines[0]
    assert not list(tmp_path.glob("*.sqlite*"))  # bad input fails before any file is made
