"""A second OS process for the shared-memory tests: publishes frames, then says how they went."""

import json
import sys
import time

import numpy as np

from services.bus import Bus, BusSettings

COUNT = 10
SHAPE = (480, 640, 3)  # 0.9 MB, a camera frame


def main() -> None:
    port, shm, pool_bytes = int(sys.argv[1]), sys.argv[2] == "on", int(sys.argv[3])
    with Bus(BusSettings.loopback(port, rig="t", shm=shm), service="peer", shm_pool_bytes=pool_bytes) as bus:
        pub = bus.publisher("eyehand/t/camera/main/frame")
        print("ready", flush=True)
        sys.stdin.readline()  # the test says go
        end = time.monotonic() + 30
        while not pub._pub.matching_status.matching and time.monotonic() < end:
            time.sleep(0.01)  # the test's subscription has not reached us yet
        time.sleep(0.2)
        for i in range(COUNT):
            pub.put_frame("main", np.full(SHAPE, i, dtype=np.uint8))
            time.sleep(0.02)
        counts = {"frames": bus.shm.frames, "fallbacks": bus.shm.fallbacks} if bus.shm else None
        print(json.dumps(counts), flush=True)
        sys.stdin.readline()  # the test says stop (or kills us)


if __name__ == "__main__":
    main()
