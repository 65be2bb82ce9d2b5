# Generates jtotp/data/example_paths.npz: 16 pick-and-place-like candidate paths for a 7-DOF arm (Panda ranges).
import numpy as np
rng = np.random.default_rng(2026)
lo = np.array([-2.8973, -1.7628, -2.8973, -3.0718, -2.8973, -0.0175, -2.8973])
hi = np.array([2.8973, 1.7628, 2.8973, -0.0698, 2.8973, 3.7525, 2.8973])
home = np.array([0.0, -0.785, 0.0, -2.356, 0.0, 1.571, 0.785])
paths = []
for i in range(16):
    pick = home + rng.uniform(-0.6, 0.6, 7) * (hi - lo) / 4
    place = home + rng.uniform(-0.6, 0.6, 7) * (hi - lo) / 4
    lift = 0.5 * (pick + place) + rng.uniform(-0.15, 0.15, 7)
    above_pick = pick + np.array([0, -0.15, 0, 0.2, 0, -0.05, 0]) 
    above_place = place + np.array([0, -0.15, 0, 0.2, 0, -0.05, 0])
    wp = np.stack([pick, above_pick, lift, above_place, place, place + rng.uniform(-0.05, 0.05, 7)])
    paths.append(np.clip(wp, lo + 0.05, hi - 0.05))
np.savez("jtotp/data/example_paths.npz", waypoints=np.array(paths),
         note="16 pick-and-place-like candidate paths (6 waypoints, 7 joints, rad) within the Franka Panda joint ranges")
