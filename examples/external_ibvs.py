#!/usr/bin/env python3
"""IBVS as an external servoscope controller, standard library only (protocol 1,
docs/external-controllers.md).

    servoscope compare han2024_2dof --controllers arkf_kmpc,external \
        --external-cmd "python3 examples/external_ibvs.py"

v = -gain * L+ e, L from the believed intrinsics and the assumed depth at the current
pixels; on an arm q_dot = -gain * (L Jc)+ e (a torque arm's joint servo tracks it).
"""
import json
import sys

GAIN = 1.0


def solve(a, b):
    """x with a x = b (Gauss-Jordan with partial pivoting); a is n x n, b n x k."""
    n = len(a)
    m = [row[:] + brow[:] for row, brow in zip(a, b)]
    for c in range(n):
        p = max(range(c, n), key=lambda r: abs(m[r][c]))
        m[c], m[p] = m[p], m[c]
        for r in range(n):
            if r != c and m[c][c] != 0.0:
                f = m[r][c] / m[c][c]
                m[r] = [x - f * y for x, y in zip(m[r], m[c])]
    return [[x / m[r][r] for x in m[r][n:]] for r in range(n)]


def pinv_times(a, e):
    """(a^T a)^-1 a^T e: the least-squares solution (a has full column rank)."""
    at = list(zip(*a))
    ata = [[sum(x * y for x, y in zip(r, c)) for c in at] for r in at]
    ate = [[sum(x * y for x, y in zip(r, e))] for r in at]
    return [row[0] for row in solve(ata, ate)]


def interaction(k, u, v, z):
    """The 2 x 6 interaction matrix of a point at pixel (u, v), depth z (pixels)."""
    x, y = (u - k["cx_px"]) / k["fx_px"], (v - k["cy_px"]) / k["fy_px"]
    fx, fy = k["fx_px"], k["fy_px"]
    return [
        [-fx / z, 0.0, fx * x / z, fx * x * y, -fx * (1 + x * x), fx * y],
        [0.0, -fy / z, fy * y / z, fy * (1 + y * y), -fy * x * y, -fy * x],
    ]


def command(prior, obs):
    rows, err = [], []
    for p, d in zip(obs["features_px"], prior["desired_px"]):
        if p is not None:
            rows += interaction(prior["intrinsics"], p[0], p[1], prior["depth_m"])
            err += [p[0] - d[0], p[1] - d[1]]
    arm = prior["actuation"] != "camera_twist"
    if not rows:
        return ("qd", [0.0] * prior["dof"]) if arm else ("twist", [0.0] * 6)
    if not arm:
        return "twist", [-GAIN * x for x in pinv_times(rows, err)]
    jc = obs["camera_jacobian"]  # 6 x dof, believed mount, known kinematics
    j = [[sum(r[i] * jc[i][c] for i in range(6)) for c in range(prior["dof"])] for r in rows]
    qd = [-GAIN * x for x in pinv_times(j, err)]
    caps = [c if c is not None else float("inf") for c in prior["joint_limits"]["qd_max_rad_s"]]
    scale = min([1.0] + [c / abs(q) for q, c in zip(qd, caps) if abs(q) > c])
    return "qd", [q * scale for q in qd]


def main():
    prior = None
    for line in sys.stdin:
        msg = json.loads(line)
        if msg["type"] == "prior":
            prior = msg
            reply = {"type": "ready"}
        elif msg["type"] == "observation":
            key, values = command(prior, msg)
            reply = {"type": "command", "step": msg["step"], key: values}
        else:  # "end"
            break
        print(json.dumps(reply), flush=True)


if __name__ == "__main__":
    main()
