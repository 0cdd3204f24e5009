#!/usr/bin/env python3
"""Rebuilds the predictor of a koopman-edmd MODEL.json with numpy alone.

Usage as a command:
    python3 model_json.py MODEL.json WINDOW.json
WINDOW.json holds {"outputs": [[x, y, yaw], ...], "inputs": [[v, delta], ...],
"future": [[v, delta], ...]}: the last `history + rate_limit_warmup + 1` poses (oldest first),
as many commands as poses less one, and the commands to predict over. The command prints the
world-frame poses after each future command as a JSON list of [x, y, yaw].

Usage as a module: `predictor(json.load(open("MODEL.json")))` returns `predict(Y, U, future)`.
The crate's tests run this file against `Model::predict` when numpy is installed.
"""
import json
import sys

import numpy as np


def monomials(variables, degree):
    """Exponent tuples of the monomials of total degree 2..degree, graded, then lexicographic
    with the first variable's exponent descending (the crate's order)."""
    def tuples(remaining, count):
        if count == 1:
            yield (remaining,)
            return
        for first in range(remaining, -1, -1):
            for rest in tuples(remaining - first, count - 1):
                yield (first,) + rest
    if variables == 0:
        return []
    return [t for total in range(2, degree + 1) for t in tuples(total, variables)]


def predictor(m):
    L = m["lifting"]
    A, B, C = (np.array(m[k], float) for k in "ABC")
    N = [np.array(n, float) for n in m["N"]]

    def model_input(u):  # u = (v, delta)
        if L["input_transform"] == "speed_times_tan_steer":
            return np.array([u[0], u[0] * np.tan(u[1])])
        return np.asarray(u, float)

    def to_frame(p, o):  # pose p in the frame of pose o
        c, s = np.cos(o[2]), np.sin(o[2])
        d = p[:2] - o[:2]
        return np.array([c * d[0] + s * d[1], -s * d[0] + c * d[1], p[2] - o[2]])

    def lift(Y, U):
        o = Y[-1] if L["frame"] == "pose" else None
        F = np.array([to_frame(y, o) if o is not None else y for y in Y])
        Um = [model_input(u) for u in U]
        cur, h, dt = F[-1], L["history"], L["dt"]

        def arg(c):  # the scaled argument of RBF and polynomial observables
            return (cur[c] - L["argument_centre"][c]) / L["argument_half_range"][c]

        def filt(c, tau, wf):
            n = min(h, max(1, int(np.ceil(wf * tau / dt - 1e-9))))
            a = np.exp(-dt / tau)
            f = Um[h - n][c]
            for u in Um[h - n + 1:]:
                f = a * f + (1 - a) * u[c]
            return f

        z = []
        for ob in L["observables"]:
            k = ob["kind"]
            if k == "state":
                z += list(cur)
            elif k == "constant":
                z += [1.0]
            elif k == "sin_cos":
                z += [f(cur[c]) for c in ob["components"] for f in (np.sin, np.cos)]
            elif k == "output_delays":
                z += [F[h - i][c] for c in ob["components"] for i in range(1, ob["delays"] + 1)]
            elif k == "output_differences":
                z += [cur[c] - F[h - i][c] for c in ob["components"]
                      for i in range(1, ob["lags"] + 1)]
            elif k == "input_delays":
                z += [Um[h - i][c] for c in ob["components"] for i in range(1, ob["delays"] + 1)]
            elif k == "filtered_inputs":
                z += [filt(c, t, ob["window_factor"]) for c in ob["components"]
                      for t in ob["time_constants"]]
            elif k == "input_trig":
                if ob.get("time_constant"):
                    s = filt(ob["input"], ob["time_constant"], ob["window_factor"])
                else:
                    s = Um[h - 1][ob["input"]]
                z += [s * np.cos(cur[ob["angle"]]), s * np.sin(cur[ob["angle"]])]
            elif k == "rbf":
                x = np.array([arg(c) for c in ob["components"]])
                for ctr in ob["centres"]:
                    r2 = np.sum((x - np.array(ctr)) ** 2) / ob["width"] ** 2
                    if ob["kernel"] == "gaussian":
                        z += [np.exp(-r2)]
                    else:
                        z += [0.5 * r2 * np.log(r2) if r2 > 0 else 0.0]
            elif k == "polynomial":
                x = [arg(c) for c in ob["components"]]
                for exponents in monomials(len(x), ob["degree"]):
                    value = 1.0
                    for base, e in zip(x, exponents):
                        value *= base ** e
                    z += [value]
            else:
                raise ValueError("unknown observable kind %r" % k)
        return np.array(z) / np.array(L["column_scale"]), o

    def rate_limited(U, start=None):  # the spec's actuator rate limits, in order
        out, prev = [], start
        for u in U:
            u = np.array(u, float)
            if prev is not None:
                for lim in m["spec"].get("input_rate_limits", []):
                    i, step = lim["input"], lim["rate"] * L["dt"]
                    u[i] = prev[i] + np.clip(u[i] - prev[i], -step, step)
            out.append(u)
            prev = u
        return out

    def predict(Y, U, future):  # world-frame poses after each future command
        U = rate_limited(U)
        future = rate_limited(future, U[-1] if len(U) else None)
        h = L["history"]
        Y, U = np.asarray(Y, float)[len(Y) - h - 1:], U[len(U) - h:]
        z, o = lift(Y, U)
        out = []
        for u in future:
            v = model_input(u)
            z = A @ z + B @ v + sum(v[i] * N[i] @ z for i in range(len(N)))
            y = C @ z
            if o is not None:
                c, s = np.cos(o[2]), np.sin(o[2])
                y = np.array([o[0] + c * y[0] - s * y[1], o[1] + s * y[0] + c * y[1], o[2] + y[2]])
            out.append(y)
        return np.array(out)

    return predict


def main(argv):
    if len(argv) != 3:
        sys.stderr.write("usage: model_json.py MODEL.json WINDOW.json\n")
        return 2
    with open(argv[1]) as f:
        model = json.load(f)
    with open(argv[2]) as f:
        window = json.load(f)
    predict = predictor(model)
    poses = predict(window["outputs"], window["inputs"], window["future"])
    json.dump([[float(v) for v in pose] for pose in poses], sys.stdout)
    sys.stdout.write("\n")
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv))
