"""Benchmark of the bridge's safe torque when commands stop (sim_bridge_pkg.simulator.SafeHold).

The seated G1 (config/sim_bridge.yaml) is held by gravity compensation + joint PD for 1 s
(seated), or moved by it towards the reach posture for 0.5 s (mid-reach); then the
commands "stop" and for 5 s of sim time the safe torque alone acts. Variants, in one run:

- damping: the former safe torque ``-d qdot`` (d <= 2 N m s/rad, inertia-capped);
- PD: joint PD to the posture at the stop (hold.* gains, inertia-capped), no gravity;
- PD + g(q) all: plus the free-floating gravity torque on every joint;
- PD + g(q) unsupported (the bridge's): plus gravity on the joints that carry no support
  link (waist, arms, head of the seated robot).

Rows: largest change of the base tilt from the stop (deg), largest joint speed (rad/s), the
largest joint drift from the held posture at the end (rad), the pelvis height change (mm).

Usage: ``.venv/bin/python bench/bench_safe_hold.py``; writes ``results/bench/safe_hold.json``.
"""

from __future__ import annotations

import json
import sys
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

from primitive_wbc import robot  # noqa: E402
from primitive_wbc.params import load_params  # noqa: E402
from sim_bridge_pkg import simulator as sm  # noqa: E402

HOLD_S = 5.0  # s of sim time without commands


def tilt_deg(q: np.ndarray) -> float:
    """Angle between the pelvis z axis and the world's, deg."""
    x, y = q[3], q[4]
    return float(np.degrees(np.arccos(np.clip(1.0 - 2.0 * (x * x + y * y), -1.0, 1.0))))


def run(case: str, variant: str) -> dict:
    cfg = sm.load_scene_config()
    hold_p = load_params("sim_bridge")["hold"]
    supports = [c for c in cfg.contact_links if c != robot.HAND_CONTACT_LINK]
    with sm.SimWorld(cfg) as w:
        m = w.pin_model
        q0 = w.initial_q()
        qr = q0.copy()
        for name, value in robot.REACH_POSTURE.items():
            qr[7 + w.joint_names.index(name)] = value
        ctl = sm.GravityPD(m, q0[7:], *sm.inertia_capped_gains(m, [q0, qr], w.dt))
        for k in range(1000 if case == "seated" else 500):
            if case == "mid-reach" and k == 0:
                ctl.q_des = qr[7:].copy()
            w.step(ctl(w.state()))
        gains = (hold_p["kp_max"], hold_p["kp_cap"], hold_p["kd_cap"])
        hold = sm.SafeHold(m, [q0, qr], w.dt, w.effort_limit, *gains, supports)
        all_joints = np.ones(w.nj)
        damping = sm.safe_damping_gains(m, [q0, qr], w.dt, 2.0)
        q, v = np.zeros(w.nq), np.zeros(w.nv)
        w.read_state(q, v)
        hold.capture(q)
        t0, z0 = tilt_deg(q), q[2]
        if variant == "PD":
            hold.compensated[:] = 0.0
        elif variant == "PD + g(q) all":
            hold.compensated[:] = all_joints
        tilt, speed = 0.0, 0.0
        for _ in range(int(round(HOLD_S / w.dt))):
            w.read_state(q, v)
            tau = -damping * v[6:] if variant == "damping" else hold.torque(q, v)
            w.step(tau)
            tilt = max(tilt, abs(tilt_deg(q) - t0))
            speed = max(speed, float(np.abs(v[6:]).max()))
        w.read_state(q, v)
        return {
            "case": case,
            "variant": variant,
            "tilt_change_max_deg": tilt,
            "joint_speed_max_rad_s": speed,
            "joint_drift_max_rad": float(np.abs(q[7:] - hold.q_hold).max()),
            "pelvis_dz_mm": 1e3 * float(q[2] - z0),
        }


def main() -> None:
    variants = ("damping", "PD", "PD + g(q) all", "PD + g(q) unsupported")
    rows = [run(case, v) for case in ("seated", "mid-reach") for v in variants]
    print(f"safe torque for {HOLD_S:.0f} s of sim time after the commands stop")
    print(f"{'case':<10} {'variant':<24} {'tilt deg':>9} {'speed rad/s':>12} {'drift rad':>10}")
    for r in rows:
        print(
            f"{r['case']:<10} {r['variant']:<24} {r['tilt_change_max_deg']:>9.2f} "
            f"{r['joint_speed_max_rad_s']:>12.2f} {r['joint_drift_max_rad']:>10.3f}"
        )
    out = ROOT / "results" / "bench"
    out.mkdir(parents=True, exist_ok=True)
    (out / "safe_hold.json").write_text(json.dumps({"hold_s": HOLD_S, "rows": rows}, indent=2))
    print(f"wrote {out / 'safe_hold.json'}")


if __name__ == "__main__":
    main()
