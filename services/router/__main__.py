"""`eyehand run router`: a router-mode Zenoh session that clients on other hosts connect to."""

from __future__ import annotations

import argparse
import logging
import signal
import threading

from services.bus import Bus, BusSettings

log = logging.getLogger("eyehand.router")


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="eyehand run router", description=__doc__)
    parser.add_argument("--zenoh-profile", default="router", help="profile (default: %(default)s)")
    parser.add_argument("--listen", action="append", default=[], metavar="ENDPOINT", help="e.g. tcp/0.0.0.0:7447")
    parser.add_argument("--connect", action="append", default=[], metavar="ENDPOINT", help="other routers")
    args = parser.parse_args(argv)
    settings = BusSettings(profile=args.zenoh_profile, listen=args.listen, connect=args.connect, mode="router")
    stop = threading.Event()
    signal.signal(signal.SIGTERM, lambda *_: stop.set())
    with Bus(settings, service="router") as bus:
        log.info("router up, zid %s, listening on %s", bus.session.info.zid(), args.listen or "profile endpoints")
        bus.declare_alive(str(bus.session.info.zid())[:16])
        try:
            while not stop.wait(0.5):
                pass
        except KeyboardInterrupt:
            pass
    log.info("router stopped")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
