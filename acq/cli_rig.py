"""``acq rig check RIG`` and ``acq twin-daq-server``: commands the main ``acq`` group mounts.

``rig check`` connects to every device of a rig file, reads a short burst and prints what it found
(rates, ranges, latency) without recording. Exit codes: 0 all devices answered, 1 a device failed
(one line naming the device and the rig-file key), 2 the rig file is invalid.
"""

from __future__ import annotations

import time
from dataclasses import dataclass
from pathlib import Path

import click
import numpy as np

from schemas.cli import error_message, suite_group
from schemas.errors import UsageError
from schemas.rig import IR_KELVIN_SCALE

from .clock import WallClock
from .devices.base import DeviceError
from .rigfile import load_rig_file


@dataclass
class CheckRow:
    family: str
    backend: str
    rate: str
    ranges: str
    latency: str


def check_rig(path: str, burst_s: float = 0.5) -> list[CheckRow]:
    """Connect each device of the rig file at ``path``, read for ``burst_s`` and describe what came.

    Raises ``RigFileError`` for an invalid file and ``DeviceError`` naming the first failing device.
    """
    from .real_rig import RigFromFile

    if not burst_s > 0:
        raise ValueError(f"burst_s must be positive, got {burst_s}")
    rig = RigFromFile(load_rig_file(path))
    clock = WallClock()
    rows, started = [], []
    try:
        for dev in rig.devices:
            dev.connect()
            dev.start(clock)
            started.append(dev)
        t0 = clock.now_ns()
        got: dict[str, list] = {d.family: [] for d in rig.devices}
        while clock.now_ns() - t0 < burst_s * 1e9:
            clock.sleep_until(clock.now_ns() + 20_000_000)
            rig.poll(clock.now_ns())
            for dev in rig.devices:
                got[dev.family].extend(dev.read())
        elapsed = (clock.now_ns() - t0) / 1e9
        for fam, dev in (("daq", rig.daq), ("camera", rig.camera), ("spindle", rig.spindle), ("robot", rig.robot)):
            rows.append(_describe(dev, rig.rig_file.backend(fam), got[dev.family], elapsed, clock))
    finally:
        for dev in started:
            try:
                dev.stop()
                dev.close()
            except Exception:
                pass
    return rows


def _describe(dev, backend: str, items: list, elapsed: float, clock) -> CheckRow:
    if not items:
        raise DeviceError(f"{dev.family} ({backend}): connected but sent no data within {elapsed:.2f} s")
    if dev.family == "daq":
        codes = np.concatenate([b.codes for b in items])
        n = len(codes)
        ranges = ", ".join(f"{c.name} {codes[:, i].min() * c.scale:.3g}..{codes[:, i].max() * c.scale:.3g} {c.unit}"
                           for i, c in enumerate(dev.channels))
        t_last = dev.t_first_ns + round((items[-1].first_index + len(items[-1].codes) - 1) * 1e9 / dev.fs_hz)
        return CheckRow("daq", backend, f"{n / elapsed:,.0f} S/s per ch (set {dev.fs_hz:,.0f}), {n} samples",
                        ranges, f"{(clock.now_ns() - t_last) / 1e3:,.0f} us behind")
    if dev.family == "thermal_camera":
        raws = np.stack([f.raw for f in items])
        t = np.array([f.t_ns for f in items])
        fps = (len(t) - 1) / ((t[-1] - t[0]) / 1e9) if len(t) > 1 else float("nan")
        return CheckRow("camera", backend, f"{fps:.1f} fps (set {dev.fps:g}), {raws.shape[2]}x{raws.shape[1]}",
                        f"{raws.min() / IR_KELVIN_SCALE - 273.15:.1f}..{raws.max() / IR_KELVIN_SCALE - 273.15:.1f} degC",
                        f"configured {dev.latency_ns / 1e6:.0f} ms")
    t = np.concatenate([b.t_ns for b in items])
    rate = (len(t) - 1) / ((t[-1] - t[0]) / 1e9) if len(t) > 1 else float("nan")
    lat = f"{(clock.now_ns() - t[-1]) / 1e6:.1f} ms since last"
    if dev.family == "spindle":
        meas = np.concatenate([b.n_meas for b in items])
        return CheckRow("spindle", backend, f"{rate:.0f} Hz", f"n_meas {meas.min():.0f}..{meas.max():.0f} rpm", lat)
    q = np.concatenate([b.q for b in items])
    return CheckRow("robot", backend, f"{rate:.0f} Hz", "q " + " ".join(f"{v:+.2f}" for v in q[-1]) + " rad", lat)


@suite_group("rig")
def rig_group() -> None:
    """Rig files: check that every device of a rig answers.

    \b
    Example:
      acq rig check data/rigs/paper.toml
    """


@rig_group.command("check")
@click.argument("rig", type=click.Path(dir_okay=False))
@click.option("--burst", "burst_s", type=float, default=0.5, show_default=True, help="Seconds to read [s].")
def rig_check_cmd(rig: str, burst_s: float) -> None:
    """Connect to each device of RIG, read a short burst, print rates, ranges and latency.

    Exit 1 names the device that failed and its rig-file key; exit 2: the rig file is invalid.

    \b
    Example:
      acq rig check data/rigs/paper.toml --burst 1.0
    """
    from rich.console import Console
    from rich.table import Table

    if not burst_s > 0:
        raise UsageError(f"--burst must be positive, got {burst_s:g}")
    rows = check_rig(rig, burst_s)
    table = Table(title=f"rig {rig}")
    for col in ("device", "backend", "rate", "ranges", "latency"):
        table.add_column(col)
    for r in rows:
        table.add_row(r.family, r.backend, r.rate, r.ranges, r.latency)
    Console(width=160).print(table)


@click.command("twin-daq-server")
@click.option("--port", type=int, default=31763, show_default=True, help="TCP port (0: any free port).")
@click.option("--host", default="127.0.0.1", show_default=True, help="Interface to bind (loopback by default).")
@click.option("--source", type=click.Choice(["twin", "sine"]), default="twin", show_default=True,
              help="twin: the twin plant cutting a line; sine: deterministic test tones.")
@click.option("--specimen", default="rib-01", show_default=True)
@click.option("--seed", type=int, default=0, show_default=True)
@click.option("--duration", "duration_s", type=float, default=None, help="Stop after this many seconds.")
def twin_daq_server_cmd(port: int, host: str, source: str, specimen: str, seed: int, duration_s: float | None):
    """Serve the twin's NI-9220 (cDAQ1Mod1, ai0..ai15) behind the NI-DAQmx gRPC service.

    \b
    Example:
      acq twin-daq-server --port 31763 --source twin --duration 600 &
      acq rig check data/rigs/twin.toml   # with [daq] backend = "nidaqmx", address = "127.0.0.1:31763"
    """
    from .devices.twins.daq_server import TwinDaqServer

    try:
        srv = TwinDaqServer(port, host=host, source=source, specimen=specimen, seed=seed, lifetime_s=duration_s)
        srv.start()
    except (OSError, ValueError, RuntimeError) as exc:
        raise UsageError(f"twin DAQ server on {host}:{port}: {error_message(exc)}") from None
    click.echo(f"serving the twin NI-9220 as cDAQ1Mod1 on {srv.address} (NI-DAQmx gRPC); Ctrl-C stops", err=True)
    try:
        while not srv.wait(0.5):
            pass
    except KeyboardInterrupt:
        pass
    finally:
        srv.stop()
        time.sleep(0.05)


@click.command("twin-serve")
@click.option("--specimen", default="rib-04", show_default=True)
@click.option("--seed", type=int, default=0, show_default=True)
@click.option("--dir", "folder", type=click.Path(path_type=Path), required=True,
              help="Empty folder for the rig file (rig.toml) and the camera's image sequence.")
@click.option("--dds-domain", type=click.IntRange(0, 232), default=0, show_default=True)
@click.option("--duration", "duration_s", type=float, default=600.0, show_default=True,
              help="Stop after this many seconds.")
def twin_serve_cmd(specimen: str, seed: int, folder: Path, dds_domain: int, duration_s: float):
    """Serve one closed-loop twin behind all four real protocols and write the rig file for it.

    The DAQ is an NI-DAQmx gRPC server, the spindle an ADS PLC (port 48898), the robot DDS joint
    states and commands, the camera a PNG sequence; DIR/rig.toml points at all four, so
    `acq rig check` and `runtime run --rig DIR/rig.toml` use the real client libraries against it.

    \b
    Example:
      acq twin-serve --specimen rib-04 --dir /tmp/served &
      runtime register rib-04 --out /tmp/rib-04.toml
      runtime run --rig /tmp/served/rig.toml --registration /tmp/rib-04.toml --specimen rib-04 --trials 1
    """
    from .devices.twins.served import ServedTwin

    if folder.exists() and any(folder.iterdir()):
        raise UsageError(f"--dir {folder} is not empty")
    try:
        served = ServedTwin(specimen, folder / "frames", seed=seed, dds_domain=dds_domain,
                            lifetime_s=duration_s).start()
    except (OSError, ValueError) as exc:
        raise UsageError(f"cannot serve the twin: {error_message(exc)}") from None
    try:
        rig = folder / "rig.toml"
        rig.write_text(served.rig_file_text())
        click.echo(f"serving twin {specimen}: rig file {rig} (DAQ {served.daq_server.address}, ADS 127.0.0.1:48898, "
                   f"DDS domain {dds_domain}); Ctrl-C stops", err=True)
        t_end = time.monotonic() + duration_s
        while time.monotonic() < t_end:
            time.sleep(0.2)
    except KeyboardInterrupt:
        pass
    finally:
        served.stop()
