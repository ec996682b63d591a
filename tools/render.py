#!/usr/bin/env python3
"""Renders OBJ meshes side by side to a PNG with matplotlib (flat-shaded, same camera).

    tools/render.py out.png a.obj [b.obj ...] [--titles "rest,deformed"] [--elev 20 --azim -60]
"""
import argparse

import matplotlib
matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
from mpl_toolkits.mplot3d.art3d import Poly3DCollection  # noqa: E402


def read_obj(path):
    v, f = [], []
    for line in open(path):
        t = line.split()
        if not t:
            continue
        if t[0] == "v":
            v.append([float(x) for x in t[1:4]])
        elif t[0] == "f":
            idx = [int(x.split("/")[0]) - 1 for x in t[1:]]
            for k in range(1, len(idx) - 1):
                f.append([idx[0], idx[k], idx[k + 1]])
    return np.array(v), np.array(f)


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("out")
    ap.add_argument("meshes", nargs="+")
    ap.add_argument("--titles", default="")
    ap.add_argument("--elev", type=float, default=20)
    ap.add_argument("--azim", type=float, default=-60)
    ap.add_argument("--up", default="y", choices=["y", "z"])
    a = ap.parse_args()
    titles = a.titles.split(",") if a.titles else a.meshes
    meshes = [read_obj(m) for m in a.meshes]
    allv = np.concatenate([v for v, _ in meshes])
    lo, hi = allv.min(0), allv.max(0)
    c, r = (lo + hi) / 2, (hi - lo).max() / 2
    fig = plt.figure(figsize=(5 * len(meshes), 5), dpi=110)
    light = np.array([0.4, 0.8, 0.5])
    light /= np.linalg.norm(light)
    for k, ((v, f), title) in enumerate(zip(meshes, titles)):
        if a.up == "y":
            v = v[:, [0, 2, 1]] * np.array([1, -1, 1])
        ax = fig.add_subplot(1, len(meshes), k + 1, projection="3d")
        tri = v[f]
        n = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
        n /= np.linalg.norm(n, axis=1, keepdims=True) + 1e-12
        shade = 0.3 + 0.7 * np.abs(n @ light)
        col = np.outer(shade, [0.85, 0.6, 0.35])
        ax.add_collection3d(Poly3DCollection(tri, facecolors=col, edgecolors="none"))
        cc = c[[0, 2, 1]] * np.array([1, -1, 1]) if a.up == "y" else c
        for set_lim, x in zip((ax.set_xlim, ax.set_ylim, ax.set_zlim), cc):
            set_lim(x - r, x + r)
        ax.set_box_aspect((1, 1, 1))
        ax.view_init(a.elev, a.azim)
        ax.set_axis_off()
        ax.set_title(title)
    plt.tight_layout()
    plt.savefig(a.out)


if __name__ == "__main__":
    main()
