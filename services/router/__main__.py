"""`eyehand run router`: a router-mode Zenoh session that clients on other hosts connect to."""

from __future__ import annotations

import argparse
import faulthandler
import logging
import os
import signal
import threading

from services.bus import Bus, BusSettings
from services.runtime import stop_on_signals

log = logging.getLogger("eyehand.router")


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="eyehand run router", description=__doc__)
    parser.add_argument("--zenoh-profile", default="router", help="profile (default: %(default)s)")
    parser.add_argument("--listen", action="append", default=[], metavar="ENDPOINT", help="e.g. tcp/0.0.0.0:7447")
    parser.add_argument("--connect", action="append", default=[], metavar="ENDPOINT", help="other routers")
    args = parser.parse_args(argv)
    settings = BusSettings(profile=args.zenoh_profile, listen=args.listen, connect=args.connect, mode="router")
    stop = stop_on_signals(signals=(signal.SIGTERM,))  # Ctrl-C stays a KeyboardInterrupt
    bus = Bus(settings, service="router")
    try:
        log.info("router up, zid %s, listening on %s", bus.session.info.zid(), args.listen or "profile endpoints")
        bus.declare_alive(str(bus.session.info.zid())[:16])
        while not stop.wait(0.5):
            pass
    except KeyboardInterrupt:
        pass
    finally:
        closed = close_within(bus, CLOSE_TIMEOUT_S)
    if not closed:
        # A supervisor stopping the router must not wait on it forever: say so, show where the close
        # hangs, and leave the rest to the OS (its sockets close with the process).
        log.warning("Zenoh session close still running after %.0f s; exiting without it", CLOSE_TIMEOUT_S)
        faulthandler.dump_traceback(all_threads=True)
        log.info("router stopped")
        logging.shutdown()
        os._exit(0)
    log.info("router stopped")
    return 0


CLOSE_TIMEOUT_S = 10.0


def close_within(bus: Bus, seconds: float) -> bool:
    """Close `bus` in a helper thread; False if it is still closing after `seconds`."""
    closer = threading.Thread(target=bus.close, name="router-close", daemon=True)
    closer.start()
    closer.join(seconds)
    return not closer.is_alive()


if __name__ == "__main__":
    raise SystemExit(main())
