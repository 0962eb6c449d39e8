"""pybullet as every stage opens it: a quiet DIRECT client and the renderer's fixed settings.

Physics settles, vision renders and the object library draws its contact sheets with the same
client and the same light, so these sit below all three.
"""

from __future__ import annotations

import os
import sys
from contextlib import contextmanager

BACKGROUND_Z = 0.9999  # z-buffer values at or above this are background


LIGHT_DIRECTION = (0.4, -1.0, 1.6)  # from the camera's side, above: fixed for every render


@contextmanager
def quiet_stdout():
    """Silence what pybullet's C code prints to stdout on import and connect."""
    sys.stdout.flush()
    saved = os.dup(1)
    devnull = os.open(os.devnull, os.O_WRONLY)
    try:
        os.dup2(devnull, 1)
        yield
    finally:
        os.dup2(saved, 1)
        os.close(saved)
        os.close(devnull)


def bullet_client():
    """A new pybullet DIRECT client (a separate physics world)."""
    with quiet_stdout():
        import pybullet as p
        import pybullet_utils.bullet_client as bc

        return p, bc.BulletClient(connection_mode=p.DIRECT)
