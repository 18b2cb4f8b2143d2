"""The companion beside an ArduRover boat.

    python -m companion --connect tcp:127.0.0.1:5760 [--config config/companion.toml]
        [--goal LAT,LON] [--output guided|actuators] [--sysid N] [--target-system N]
        [--disc-radius-m R] [--hull-radius-m r] [--duration S] [--stats FILE.json]
        [--record FILE.rrd --recording-id ID [--viewer ADDR]]
        [--ais tcp:HOST:PORT | udpin:HOST:PORT | DEVICE,BAUD ...]

Exit codes: 0 ran, 2 bad input (nothing ran).
"""

from __future__ import annotations

import argparse
import dataclasses
import signal
import sys
from pathlib import Path
from typing import Sequence

from companion.config import ConfigError


def _latlon(text: str) -> tuple[float, float]:
    try:
        lat, lon = (float(x) for x in text.split(","))
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected LAT,LON in degrees, got {text!r}") from None
    if not (-90.0 <= lat <= 90.0 and -180.0 <= lon <= 180.0):
        raise argparse.ArgumentTypeError(f"LAT,LON out of range: {text!r}")
    return lat, lon


def build_parser() -> argparse.ArgumentParser:
    ap = argparse.ArgumentParser(prog="python -m companion", description=__doc__.splitlines()[0])
    ap.add_argument("--connect", required=True, help="udpin:0.0.0.0:14550 | udpout:HOST:PORT | tcp:HOST:PORT | /dev/ttyUSB0,57600")
    ap.add_argument("--config", type=Path, default=None, help="companion settings (default config/companion.toml)")
    ap.add_argument("--goal", type=_latlon, default=None, help="LAT,LON used when the autopilot has no mission")
    ap.add_argument("--output", choices=("guided", "actuators"), default=None, help="overrides [link] output")
    ap.add_argument("--sysid", type=int, default=255, help="our MAVLink system id (RC overrides need MAV_GCS_SYSID)")
    ap.add_argument("--target-system", type=int, default=None, help="autopilot system id (default: the first seen)")
    ap.add_argument("--disc-radius-m", type=float, default=3.5, help="own disc R = r + delta (m)")
    ap.add_argument("--hull-radius-m", type=float, default=2.0, help="own hull radius r (m)")
    ap.add_argument("--duration", type=float, default=None, help="stop after S seconds (wall clock)")
    ap.add_argument("--guided-always", action="store_true", help="overrides [link] guided_always = true")
    ap.add_argument("--arm", action="store_true", help="overrides [link] arm = true")
    ap.add_argument("--signing-key", type=Path, default=None,
                    help="MAVLink 2 signing key file (overrides [link] signing_key_file; chmod 600)")
    ap.add_argument("--allow-unsigned", action="store_true", help="with a key, accept unsigned frames too")
    ap.add_argument("--name", default="own", help="vessel name in logs and stats")
    ap.add_argument("--stats", type=Path, default=None, help="write a stats JSON here at exit")
    ap.add_argument("--record", type=Path, default=None, help="write a rerun recording (.rrd)")
    ap.add_argument("--recording-id", default=None, help="rerun recording id (share it to merge recordings)")
    ap.add_argument("--viewer", default=None, metavar="ADDR",
                    help="with --record, also stream to a running rerun viewer (PORT, HOST:PORT or rerun+http URL)")
    ap.add_argument("--hazards", type=Path, default=None, metavar="FILE.geojson",
                    help="charted hazards (GeoJSON, WGS-84): polygons and points with properties.radius_m")
    ap.add_argument("--ais", action="append", default=[], metavar="URL",
                    help="direct NMEA AIS input, repeatable: tcp:HOST:PORT | udpin:0.0.0.0:10110 | /dev/ttyUSB1,38400 "
                         "(preferred over the autopilot's AIS_VESSEL, which a ground station can starve)")
    return ap


def main(argv: Sequence[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    from companion.settings import load_settings
    from companion.vessel import load_vessel
    try:
        settings = load_settings(args.config) if args.config else load_settings()
        vessel = load_vessel(settings.vessel_model)
    except ConfigError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    if settings.guidance.form != "decentralized":
        from companion.settings import DEFAULT_PATH
        print(f"error: {args.config or DEFAULT_PATH}: [guidance] form = {settings.guidance.form!r}: the companion "
              "steers one boat and cannot solve for the others; use \"decentralized\"", file=sys.stderr)
        return 2
    if args.viewer is not None:
        from companion.recorder import viewer_url
        try:
            if not args.record:
                raise ValueError("--viewer needs --record FILE.rrd")
            viewer_url(args.viewer)
        except ValueError as exc:
            print(f"error: {exc}", file=sys.stderr)
            return 2
    if not 0 < args.hull_radius_m <= args.disc_radius_m:
        print("error: need 0 < --hull-radius-m <= --disc-radius-m", file=sys.stderr)
        return 2
    link_over = {}
    if args.output:
        link_over["output"] = args.output
    if args.guided_always:
        link_over["guided_always"] = True
    if args.arm:
        link_over["arm"] = True
    if link_over:
        settings = dataclasses.replace(settings, link=dataclasses.replace(settings.link, **link_over))

    from companion.cli_errors import BAD_INPUT, check_writable, report_bad_input
    from companion.link.ais_input import AisInput
    from companion.link.connection import Link
    from companion.node import Node, NodeOptions
    try:  # before connecting: the stats and the recording must not be lost at exit
        check_writable(args.stats, "--stats")
        check_writable(args.record, "--record")
    except BAD_INPUT as exc:
        return report_bad_input("python -m companion", exc)

    def log(text: str) -> None:
        print(f"[companion {args.name}] {text}", file=sys.stderr, flush=True)

    if args.hazards is not None:   # refuse a bad file now, not when the first fix arrives
        from companion.geodesy import DEFAULT_HOME
        from companion.hazards import HazardFileError, load_hazards
        try:
            load_hazards(args.hazards, DEFAULT_HOME)
        except HazardFileError as exc:
            print(f"error: --hazards: {exc}", file=sys.stderr)
            return 2
    ais_inputs = []
    try:
        for url in args.ais:
            ais_inputs.append(AisInput(url, log=log))
    except (OSError, ValueError) as exc:
        print(f"error: {exc}", file=sys.stderr)
        for inp in ais_inputs:
            inp.close()
        return 2
    key = None
    key_file = args.signing_key or settings.link.signing_key_file
    if key_file is not None:
        from companion.link.signing import KeyFileError, load_key
        try:
            key = load_key(key_file)
        except KeyFileError as exc:
            print(f"error: {exc}", file=sys.stderr)
            return 2
    try:  # a refused TCP connect or an absent serial device is retried inside the link, with back-off
        link = Link(args.connect, source_system=args.sysid, log=log, signing_key=key,
                    allow_unsigned=args.allow_unsigned or settings.link.allow_unsigned)
    except (OSError, ValueError, OverflowError) as exc:  # OverflowError: pymavlink's bind of a port > 65535
        print(f"error: cannot open {args.connect}: {exc}", file=sys.stderr)
        return 2
    from companion.kernels import compile_kernels   # every input checked: now, not at the first encounter
    log(f"control kernels ready in {compile_kernels():.1f} s")
    recorder = None
    if args.record:
        from companion.recorder import LiveRecorder
        recorder = LiveRecorder(args.record, app_id="usv_companion", recording_id=args.recording_id,
                                vessel_name=args.name, viewer=args.viewer)
    node = Node(link, settings, vessel,
                NodeOptions(disc_radius_m=args.disc_radius_m, hull_radius_m=args.hull_radius_m,
                            target_system=args.target_system, goal_latlon_deg=args.goal, name=args.name,
                            hazards_path=str(args.hazards) if args.hazards else None),
                log=log, recorder=recorder, ais_inputs=ais_inputs)
    stop = []
    signal.signal(signal.SIGTERM, lambda *_: stop.append(True))
    try:
        node.run(args.duration, should_stop=lambda: bool(stop))
    except KeyboardInterrupt:
        pass
    finally:
        node.shutdown()
        if args.stats:
            node.write_stats(args.stats)
        if recorder is not None:
            recorder.close()
        for inp in ais_inputs:
            inp.close()
        link.close()
    return 0


if __name__ == "__main__":
    sys.exit(main())
