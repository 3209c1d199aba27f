"""A second OS process for record/replay tests: publishes commands (signed, as a controller's), frames
and a schema-less blob."""

import sys
import time

import numpy as np

from schemas import JointCommand
from schemas.signing import SessionKey
from services.bus import Bus, BusSettings


def main() -> None:
    port, rig, n = int(sys.argv[1]), sys.argv[2], int(sys.argv[3])
    with Bus(BusSettings.loopback(port, rig=rig), service="pub") as bus:
        key = SessionKey()
        cmd = bus.publisher(f"eyehand/{rig}/robot/arm/command", seal=key.sign)
        cam = bus.publisher(f"eyehand/{rig}/camera/main/frame")
        blob = bus.publisher(f"eyehand/{rig}/extra/blob")
        end = time.monotonic() + 10
        while not cmd._pub.matching_status.matching and time.monotonic() < end:
            time.sleep(0.01)  # the recorder's subscription has not reached us yet
        time.sleep(0.2)
        rng = np.random.default_rng(0)
        for i in range(n):
            cmd.put(JointCommand(session=key.session, robot="arm", q=[0.01 * i, -0.5]))
            if i % 3 == 0:
                cam.put_frame("main", rng.integers(0, 256, (24, 32, 3), dtype=np.uint8), world_seq=i)
            if i % 10 == 0:
                blob.put_bytes(b"not msgpack %d" % i)
            time.sleep(0.004 + 0.04 * (i % 4 == 0))  # uneven spacing, so replay timing is a real check
        print("sent", flush=True)


if __name__ == "__main__":
    main()
