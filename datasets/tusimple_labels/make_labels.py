"""How datasets/tusimple_labels/labels.json was made (see README.md): the ego lane's two markings
and their near straight rows from the TuSimple instance masks (lanefollow.evaluate.
ego_segments_from_instances), then the marking centre measured on the image by perpendicular
profiles (the method of ../granite_labels/make_labels.py and lanes_udacity_p1/LABELS.md: the
midpoint of the half-maximum crossings around the peak), a robust line through the centres,
shortened from the far end until a quadratic departs from it by <= 1 px (the highway rule).

Run from the repository root: .venv/bin/python datasets/tusimple_labels/make_labels.py
(writes labels.new.json next to this file)."""
# ruff: noqa
import json
import sys
from pathlib import Path

import cv2
import numpy as np
from scipy.ndimage import map_coordinates

sys.path.insert(0, str(Path(__file__).resolve().parents[2]))
from lanefollow.evaluate import ego_segments_from_instances  # noqa: E402

HERE = Path(__file__).resolve().parent
DATA = Path("/work/shared/data/lanes_tusimple_lanenet")
REL = "../../../shared/data/lanes_tusimple_lanenet"
HALFS = (24.0, 18.0, 14.0)   # profile half-widths tried (the masks lie up to ~15 px off the paint)
MIN_CONTRAST = 45.0          # white-channel peak over the higher side minimum (paint, not concrete texture)
TOL = 1.0                    # near-straight: quadratic within 1 px of the line (LABELS.md, highway)
ALONG = 4                    # profiles averaged over +-4 px along the line
MAX_RMS = 1.5                # centre noise of worn dashes at 1280 px


def centres(white, rough, half):
    xb, yb, xt, yt = rough
    p0, p1 = np.array([xb, yb], float), np.array([xt, yt], float)
    L = np.linalg.norm(p1 - p0)
    d = (p1 - p0) / L
    n = np.array([-d[1], d[0]])
    h, w = white.shape
    offs = np.arange(-half, half + 0.01, 0.25)
    out = []
    for t in np.arange(0, L + 0.01, 1.0):
        c = p0 + t * d
        pts = c[None, :] + offs[:, None] * n[None, :]
        if not ((pts[:, 0] >= 0.5) & (pts[:, 0] <= w - 1.5) & (pts[:, 1] >= 0) & (pts[:, 1] <= h - 1)).all():
            continue   # profile cut by the image border
        # averaged over ALONG px along the line: the raised markers on the paint (dark bars
        # across it) and worn spots do not move the centre
        p = np.mean([map_coordinates(white, [pts[:, 1] + a * d[1], pts[:, 0] + a * d[0]], order=1)
                     for a in np.arange(-ALONG, ALONG + 0.01)], axis=0)
        k = int(np.argmax(p))
        if k == 0 or k == len(p) - 1:
            continue
        bg = max(p[:k].min(), p[k + 1:].min())
        if p[k] - bg < MIN_CONTRAST:
            continue
        hm = 0.5 * (p[k] + bg)
        i = k
        while i > 0 and p[i] >= hm:
            i -= 1
        j = k
        while j < len(p) - 1 and p[j] >= hm:
            j += 1
        if p[i] >= hm or p[j] >= hm:
            continue
        step = offs[1] - offs[0]
        ol = offs[i] + (hm - p[i]) / (p[i + 1] - p[i]) * step
        orr = offs[j - 1] + (p[j - 1] - hm) / (p[j - 1] - p[j]) * step
        out.append(c + 0.5 * (ol + orr) * n)
    return np.array(out).reshape(-1, 2)


def line2d(P):
    m = P.mean(0)
    _, _, vt = np.linalg.svd(P - m)
    d = vt[0]
    return m, (-d if d[1] > 0 else d)


def robust(P):
    # RANSAC first (seeded: the labels are reproducible): centres on texture or a seam beside
    # the paint are many in the gaps between dashes, so a least-squares start is pulled off
    rng = np.random.default_rng(0)
    best = np.ones(len(P), bool)
    if len(P) >= 10:
        nb = -1
        for _ in range(300):
            a, b = rng.choice(len(P), 2, replace=False)
            d = P[b] - P[a]
            if np.hypot(*d) < 10:
                continue
            d = d / np.hypot(*d)
            inl = np.abs((P - P[a]) @ np.array([-d[1], d[0]])) <= 1.5
            if inl.sum() > nb:
                nb, best = int(inl.sum()), inl
    keep = best
    for _ in range(8):
        m, d = line2d(P[keep])
        nrm = np.array([-d[1], d[0]])
        r = (P - m) @ nrm
        mad = np.median(np.abs(r[keep])) + 1e-6
        nk = np.abs(r) <= max(3 * 1.4826 * mad, 0.75)
        if (nk == keep).all():
            break
        keep = nk
    return m, d, keep


def straight(P):
    """P ordered from the near (bottom) end; shorten the far end until quadratic ~ line."""
    n = len(P)
    while n >= 10:
        m, d, keep = robust(P[:n])
        Q = P[:n][keep]
        nrm = np.array([-d[1], d[0]])
        t, r = (Q - m) @ d, (Q - m) @ nrm
        q = np.polyfit(t, r, 2)
        tt = np.linspace(t.min(), t.max(), 20)
        rms = float(np.sqrt(np.mean(r ** 2)))
        if np.max(np.abs(np.polyval(q, tt))) <= TOL and rms <= MAX_RMS:
            return Q, m, d, rms, t
        n -= max(1, n // 50)
    return None


def measure(white, rough):
    best = None
    for hw in HALFS:
        P = centres(white, rough, hw)
        g = straight(P) if len(P) >= 10 else None
        if g is not None and (best is None or len(g[0]) > len(best[0])):
            best = g
    return best


def main():
    out = []
    for i in range(6):
        mask = cv2.imread(str(DATA / "gt_instance_image" / f"{i:04d}.png"), cv2.IMREAD_UNCHANGED)
        img = cv2.imread(str(DATA / "image" / f"{i:04d}.png"))
        h, w = mask.shape
        white = img.min(axis=2).astype(float)
        rough = ego_segments_from_instances(mask)
        e = {"file": f"{REL}/image/{i:04d}.png", "width": w, "height": h}
        note = []
        for side in ("left", "right"):
            r = rough[side]
            e[f"mask_{side}"] = None if r is None else [round(v, 2) for v in r]
            if r is None:
                e[side] = None
                note.append(f"{side}: no marking in the mask")
                continue
            got = measure(white, r)
            if got is not None:
                # pass 2: the rough line re-centred on the pass-1 fit, over the mask's rows
                Q, m, d, rms, t = got
                at_y = lambda y: float(m[0] + (y - m[1]) * d[0] / d[1])
                g2 = measure(white, (at_y(r[1]), r[1], at_y(r[3]), r[3]))
                if g2 is not None and len(g2[0]) >= len(got[0]):
                    got = g2
            if got is None:
                e[side] = None
                note.append(f"{side}: FIT FAILED")
                continue
            Q, m, d, rms, t = got
            a, b = m + t.min() * d, m + t.max() * d
            bot, top = (a, b) if a[1] > b[1] else (b, a)
            e[side] = [round(float(v), 2) for v in (bot[0], bot[1], top[0], top[1])]
            note.append(f"{side}: {len(Q)} profiles over y {top[1]:.0f}-{bot[1]:.0f}, "
                        f"rms {rms:.2f} px")
        e["notes"] = "; ".join(note)
        out.append(e)
        print(i, e["left"], e["right"], "|", e["notes"])
    (HERE / "labels.new.json").write_text(json.dumps(
        {"format": "kartvo-lane-labels/1", "images": out}, indent=1) + "\n")


if __name__ == "__main__":
    main()
