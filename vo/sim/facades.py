"""Procedural facades for the vertical surfaces around the track (buildings, fences, hedges,
stands, billboards, containers, poles). Each is a BGR strip ``rows × cols`` at the wall-atlas
resolution, row 0 at the top (height ``zmax``); pixels above the object's outline are sky.
Seeded, so the same section always looks the same; varied, so two places look different."""

from __future__ import annotations

import string

import cv2
import numpy as np

from vo.sim.textures import colour, speckle, value_noise

SKY = np.array([236, 212, 182], np.float32)  # BGR pale blue
KINDS = ("building", "fence", "hedge", "stand", "billboards", "container")


def _rows_for(z0: float, z1: float, zmax: float, res: float) -> tuple[int, int]:
    """Atlas row range [r0, r1) of heights z0 < z1 (row 0 is z = zmax)."""
    return int(round((zmax - z1) / res)), int(round((zmax - z0) / res))


def _text(rng: np.random.Generator) -> str:
    n = int(rng.integers(3, 9))
    return "".join(rng.choice(list(string.ascii_uppercase + string.digits), n))


def _trees(img: np.ndarray, top_z: float, zmax: float, res: float,
           rng: np.random.Generator) -> None:
    """Tree crowns with a ragged top up to ``top_z`` painted over sky rows."""
    h, w = img.shape[:2]
    rough = value_noise((1, w), max(4.0, 1.5 / res), rng, 3)[0]
    top = np.clip(top_z - 1.2 + 1.2 * (rough + 1) / 2, 0.5, zmax - 0.05)
    rows = np.arange(h)[:, None]
    mask = rows >= ((zmax - top) / res)[None, :]
    leaf = value_noise((h, w), max(2.0, 0.25 / res), rng, 3)
    leaf = 0.6 * leaf + 0.5 * speckle((h, w), 0.02, 1.5, rng) + 0.3 * speckle((h, w), 0.01, 3, rng)
    g = colour(rng, (45, 105, 60), 15)
    tex = g[None, None, :] * (0.75 + 0.45 * leaf[..., None])
    img[mask] = tex[mask]


def facade(kind: str, cols: int, rows: int, res: float, zmax: float,
           rng: np.random.Generator) -> tuple[np.ndarray, float]:
    """(strip BGR uint8, top height in metres) of one wall section of ``kind``."""
    img = np.empty((rows, cols, 3), np.float32)
    img[:] = SKY
    later = []  # text drawing needs the 8-bit image: done at the end
    fine = value_noise((rows, cols), max(2.0, 0.1 / res), rng, 2)[..., None]
    if kind == "building":
        top = float(rng.uniform(3.2, zmax - 0.3))
        base = colour(rng, [(70, 80, 150), (190, 200, 205), (120, 125, 130), (110, 170, 200),
                            (60, 75, 95)][int(rng.integers(0, 5))], 18)
        r0, r1 = _rows_for(0, top, zmax, res)
        bh = max(2, int(round(0.075 / res)))
        bw = bh * 3
        brick = rng.uniform(0.82, 1.12, (rows // bh + 2, cols // bw + 3)).astype(np.float32)
        bt = cv2.resize(brick, (brick.shape[1] * bw, brick.shape[0] * bh),
                        interpolation=cv2.INTER_NEAREST)
        odd = (np.arange(rows) // bh) % 2 == 1
        tex = np.where(odd[:, None], bt[:rows, bw // 2:bw // 2 + cols], bt[:rows, :cols])
        mortar = ((np.arange(rows) % bh) == 0)[:, None] | (((np.arange(cols)[None, :]
                                                            + odd[:, None] * (bw // 2)) % bw) == 0)
        tex = np.where(mortar, 0.7, tex)
        img[r0:r1] = base * tex[r0:r1, :, None] * (0.92 + 0.12 * fine[r0:r1])
        # windows
        sx = float(rng.uniform(1.6, 3.2))
        ww, wh = float(rng.uniform(0.7, 1.3)), float(rng.uniform(0.9, 1.5))
        glass = colour(rng, (90, 70, 50), 25)
        for z in np.arange(0.9, top - wh - 0.3, 3.0):
            for x in np.arange(rng.uniform(0.3, sx), cols * res - ww, sx):
                if rng.uniform() < 0.12:
                    continue
                a, b = _rows_for(z, z + wh, zmax, res)
                c0, c1 = int(x / res), int((x + ww) / res)
                img[a - 2:b + 2, c0 - 2:c1 + 2] = (225, 225, 225)
                grad = np.linspace(1.25, 0.7, b - a, dtype=np.float32)[:, None, None]
                img[a:b, c0:c1] = glass * grad * (0.9 + 0.2 * rng.uniform())
        if rng.uniform() < 0.6:
            z = float(rng.uniform(1.0, max(1.1, top - 0.8)))
            a, _ = _rows_for(z, z + 0.5, zmax, res)
            later.append((_text(rng), (int(rng.uniform(0, max(1, cols - 200))), a + 20),
                          cv2.FONT_HERSHEY_DUPLEX, 0.9, colour(rng, (40, 40, 40), 40).tolist(), 2))
    elif kind == "fence":
        top = float(rng.uniform(1.2, 2.0))
        _trees(img, float(rng.uniform(3.0, 5.5)), zmax, res, rng)
        r0, r1 = _rows_for(0, top, zmax, res)
        pw = max(3, int(round(float(rng.uniform(0.09, 0.15)) / res)))
        wood = colour(rng, (60, 100, 140), 25)
        plank = rng.uniform(0.75, 1.15, cols // pw + 2).astype(np.float32)
        pv = np.repeat(plank, pw)[:cols]
        gap = (np.arange(cols) % pw) == 0
        grain = value_noise((r1 - r0, cols), max(2.0, 0.02 / res), rng, 2)
        tex = wood * (pv[None, :, None] * (0.9 + 0.15 * grain[..., None]))
        tex[:, gap] *= 0.35
        img[r0:r1] = tex
    elif kind == "hedge":
        top = float(rng.uniform(1.6, 3.0))
        _trees(img, float(rng.uniform(4.0, 5.8)), zmax, res, rng)
        rough = value_noise((1, cols), max(3.0, 0.6 / res), rng, 3)[0]
        ht = top + 0.25 * rough
        mask = np.arange(rows)[:, None] >= ((zmax - ht) / res)[None, :]
        leaf = (0.6 * value_noise((rows, cols), max(2.0, 0.06 / res), rng, 3)
                + 0.6 * speckle((rows, cols), 0.03, 1.5, rng))
        g = colour(rng, (40, 120, 50), 15)
        tex = g * (0.65 + 0.5 * (leaf[..., None] + 1) / 2)
        img[mask] = tex[mask]
    elif kind == "stand":
        top = float(rng.uniform(3.0, 4.5))
        r0, r1 = _rows_for(0, top, zmax, res)
        img[r0:r1] = colour(rng, (150, 150, 150), 20) * (0.9 + 0.15 * fine[r0:r1])
        tier = max(4, int(round(0.4 / res)))
        seat_w = max(2, int(round(0.45 / res)))
        seats = rng.uniform(0, 1, ((r1 - r0) // tier + 1, cols // seat_w + 1))
        pal = np.array([colour(rng, (40, 40, 200), 30), colour(rng, (200, 120, 30), 30),
                        colour(rng, (240, 240, 240), 10), colour(rng, (30, 160, 220), 30)])
        idx = (seats * len(pal)).astype(int).clip(0, len(pal) - 1)
        block = pal[idx]
        bt = cv2.resize(block.astype(np.float32), (block.shape[1] * seat_w, block.shape[0] * tier),
                        interpolation=cv2.INTER_NEAREST)[:r1 - r0 - tier, :cols]
        img[r0 + tier:r0 + tier + bt.shape[0], :bt.shape[1]] = bt
        img[r0:r0 + tier] = (50, 50, 55)  # roof edge
        for c in range(int(rng.integers(0, 40)), cols, int(round(4.0 / res))):
            img[r0:r1, c:c + max(2, int(0.15 / res))] = (90, 90, 95)  # pillars
    elif kind == "billboards":
        top = float(rng.uniform(1.3, 2.2))
        if rng.uniform() < 0.6:
            _trees(img, float(rng.uniform(3.0, 5.0)), zmax, res, rng)
        r0, r1 = _rows_for(0, top, zmax, res)
        img[r0:r1] = colour(rng, (120, 120, 115), 20) * (0.9 + 0.15 * fine[r0:r1])
        x = 0
        while x < cols:
            pw = int(round(float(rng.uniform(1.8, 3.2)) / res))
            a, b = _rows_for(0.3, top - 0.1, zmax, res)
            bg = colour(rng, tuple(rng.uniform(30, 230, 3)), 0)
            img[a:b, x + 2:min(cols, x + pw - 2)] = bg
            fg = (255 - bg).tolist()
            later.append((_text(rng), (x + 8, b - (b - a) // 3), cv2.FONT_HERSHEY_SIMPLEX,
                          float(rng.uniform(0.8, 1.4)), fg, 3))
            if rng.uniform() < 0.5:
                cv2.circle(img, (x + pw - 25, a + 20), 14, colour(rng, (200, 200, 30), 60).tolist(),
                           -1, cv2.LINE_AA)
            x += pw
    elif kind == "container":
        top = 2.6
        r0, r1 = _rows_for(0, top, zmax, res)
        base = colour(rng, tuple(rng.uniform(40, 200, 3)), 0)
        ridge = (0.85 + 0.2 * np.sin(np.arange(cols) * 2 * np.pi * res / 0.15)).astype(np.float32)
        img[r0:r1] = base * ridge[None, :, None] * (0.9 + 0.15 * fine[r0:r1])
        later.append((_text(rng)[:4], (int(rng.uniform(5, max(6, cols - 150))), r0 + 40),
                      cv2.FONT_HERSHEY_SIMPLEX, 1.0, (240, 240, 240), 2))
        for c in range(0, cols, int(round(6.0 / res))):
            img[r0:r1, c:c + 3] *= 0.5
    elif kind == "pole":
        top = float(rng.uniform(3.5, 5.0))
        r0, r1 = _rows_for(0, top, zmax, res)
        img[r0:r1] = colour(rng, (150, 150, 155), 15) * (0.9 + 0.15 * fine[r0:r1])
        for z in np.arange(0.3, top, 0.6):  # reflective bands
            a, b = _rows_for(z, z + 0.1, zmax, res)
            img[a:b] = (30, 40, 210) if int(z / 0.6) % 2 else (240, 240, 240)
    elif kind in PROP_KINDS:
        return prop_facade(kind, cols, rows, res, zmax, rng)
    else:
        raise ValueError(kind)
    # dirt, stains and grit on every surface: sharp blobs a feature detector can localise
    dirt = speckle((rows, cols), 0.004, 2.0, rng)[..., None]
    obj = np.any(img != SKY, axis=2)[..., None]
    img = np.where(obj, img * (1.0 + 0.18 * dirt), img)
    # ambient occlusion at the base
    ao = max(2, int(round(0.25 / res)))
    img[rows - ao:] *= np.linspace(1.0, 0.6, ao, dtype=np.float32)[:, None, None]
    out = np.clip(img, 0, 255).astype(np.uint8)
    for text, org, font, scale, col, thick in later:
        cv2.putText(out, text, org, font, scale, col, thick, cv2.LINE_AA)
    return out, top


PROP_KINDS = ("crate", "cone", "barrel", "tyres")


def prop_facade(kind: str, cols: int, rows: int, res: float, zmax: float,
                rng: np.random.Generator) -> tuple[np.ndarray, float]:
    """Small objects beside the track (crates, cones, barrels, tyre stacks)."""
    img = np.empty((rows, cols, 3), np.float32)
    img[:] = SKY
    top = {"crate": rng.uniform(0.4, 1.5), "cone": rng.uniform(0.3, 0.5),
           "barrel": rng.uniform(0.6, 1.0), "tyres": rng.uniform(0.4, 1.2)}[kind]
    r0, r1 = _rows_for(0, float(top), zmax, res)
    n = r1 - r0
    z = (zmax - (r0 + np.arange(n) + 0.5) * res)[:, None]
    if kind == "crate":
        base = colour(rng, (70, 120, 160), 25)
        plank = (np.floor(z / 0.1) % 2) * 0.12 + 0.9
        tex = base * plank[..., None] * np.ones((1, cols, 1), np.float32)
        tex[:, ::max(2, int(0.25 / res))] *= 0.5
    elif kind == "cone":
        band = ((z > 0.12) & (z < 0.2)) | ((z > 0.26) & (z < 0.32))
        tex = np.where(band[..., None], np.float32([235, 235, 235]),
                       colour(rng, (30, 110, 240), 15))
        tex = tex * np.ones((1, cols, 1), np.float32)
    elif kind == "barrel":
        base = colour(rng, tuple(rng.uniform(30, 220, 3)), 0)
        rib = (np.abs((z / top) % 0.33 - 0.16) < 0.02)
        tex = np.where(rib[..., None], base * 0.5, base) * np.ones((1, cols, 1), np.float32)
    else:  # tyre stack
        ring = (np.abs((z % 0.2) - 0.1) < 0.07)
        tex = np.where(ring[..., None], np.float32([40, 40, 42]), np.float32([95, 95, 100]))
        tex = tex * np.ones((1, cols, 1), np.float32)
    spk = speckle((n, cols), 0.02, 1.0, rng)[..., None]
    img[r0:r1] = np.clip(tex * (1 + 0.25 * spk), 0, 255)
    out = np.clip(img, 0, 255).astype(np.uint8)
    if kind in ("crate", "barrel") and cols > 30:
        cv2.putText(out, _text(rng)[:3], (int(rng.integers(0, max(1, cols - 30))), r1 - 4),
                    cv2.FONT_HERSHEY_PLAIN, 0.8, (20, 20, 20), 1, cv2.LINE_AA)
    return out, float(top)
