"""T1 transitions on the real embryo movie, scored against what the eye sees.

Run: python benchmarks/eval_real_t1.py [--from OUTDIR] [--crops DIR] [--tables FILE]
[--settings]

The embryo epidermis (21 frames) is segmented (``segment_stack``) and tracked (``track``)
with the defaults, or an earlier ``segtopo run`` folder is read (``--from OUTDIR``: its
``tracks.csv``, ``t1.csv``). Its T1 rows are grouped into calls: a loss of (a, b) and a gain
of (c, d) in one frame, four distinct cells whose pair midpoints lie within 15 px, are one
exchange; any other row is a call of its own. Each call is scored against
``benchmarks/data/embryo_t1_by_eye.csv`` (frame, y, x of a call we looked at, its verdict
``true`` / ``false`` / ``unsure`` and what we saw): a call matches a judged one within 1 frame
and 10 px. Precision = true / (true + false) among the calls that match a judged one (strict;
unsure calls left out) and (true + unsure) / judged (lenient). The judged calls are a seeded
random sample of the interior calls of the defaults, plus a sample of the calls that only the
naive baseline (every change of contact, ``--persistence 1`` without dating) makes; recall
cannot be measured this way (no list of every T1 in the movie).

``--settings`` also scores ``find_t1`` at the settings of ``bench_t1.py`` on the same tracks
and neighbour pairs, each call against every judged call (both samples); ``--tables FILE``
keeps the tracks and pairs of the run in FILE (a pickle) and reads them from it when it exists,
so another checkout's ``find_t1`` (on PYTHONPATH) is scored on the very same tracking.

``--crops DIR`` writes one PNG per call of the sample (raw frames t-2 .. t+2, 5 x enlarged,
bottom row with our outlines: the pair that loses contact in red and orange, the pair that
gains it in cyan and green), the pictures the verdicts were made from.

Writes ``benchmarks/results/real_t1.csv``.
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path

import numpy as np
import pandas as pd
from bench_t1 import SETTINGS, naive_t1  # the same baseline as on the synthetic movies

ROOT = Path(__file__).resolve().parent
DATA = ROOT.parent.parent / "shared" / "data"
if not DATA.is_dir():
    DATA = Path("/work/shared/data")
EMBRYO = DATA / "embryo_epidermis" / "image_data"
BY_EYE = ROOT / "data" / "embryo_t1_by_eye.csv"
PAIR_RADIUS = 15.0  # px between the midpoints of a loss and a gain of one exchange
MATCH_RADIUS = 10.0  # px between a call and a judged one
SAMPLE = {"default": 24, "naive only": 12}


def calls_from(t1: pd.DataFrame, tracks: pd.DataFrame) -> pd.DataFrame:
    """Group T1 rows into calls: frame, y, x, lost (a, b or -1), gained (c, d or -1), border.

    A loss and a gain in one frame, of four distinct cells whose pair midpoints lie within
    ``PAIR_RADIUS`` px, are one exchange (closest first); other rows are calls alone.
    """
    pos = tracks.set_index(["frame", "track_id"])[["y", "x", "is_border"]]
    pos = pos[~pos.index.duplicated()]

    def at(frames, ids):
        return pos.reindex(pd.MultiIndex.from_arrays([frames, ids])).to_numpy()

    ev = t1.reset_index(drop=True)
    pa, pb = at(ev["frame"], ev["track_a"]), at(ev["frame"], ev["track_b"])
    pa, pb = pa.astype(float), pb.astype(float)  # NaN where a cell is not in the table
    ev = ev.assign(y=(pa[:, 0] + pb[:, 0]) / 2, x=(pa[:, 1] + pb[:, 1]) / 2,
                   border=(pa[:, 2] != 0) | (pb[:, 2] != 0))
    lost, gained = ev[ev["kind"] == "lost"], ev[ev["kind"] == "gained"]
    cand = lost.reset_index().merge(gained.reset_index(), on="frame", suffixes=("_l", "_g"))
    dist = np.hypot(cand["y_l"] - cand["y_g"], cand["x_l"] - cand["x_g"])
    lo_, gain_ = cand[["track_a_l", "track_b_l"]].to_numpy(), cand[["track_a_g", "track_b_g"]]
    distinct = ~(lo_[:, :, None] == gain_.to_numpy()[:, None, :]).any(axis=(1, 2))
    cand = cand[distinct & (dist <= PAIR_RADIUS)].assign(dist=dist)
    cand = cand.sort_values(["dist", "index_l", "index_g"], kind="stable")
    cand = cand.drop_duplicates("index_l").drop_duplicates("index_g")
    rows = [{"frame": r.frame, "y": (r.y_l + r.y_g) / 2, "x": (r.x_l + r.x_g) / 2,
             "lost_a": r.track_a_l, "lost_b": r.track_b_l, "gained_a": r.track_a_g,
             "gained_b": r.track_b_g, "border": bool(r.border_l or r.border_g)}
            for r in cand.itertuples()]
    used = set(cand["index_l"]) | set(cand["index_g"])
    for i, r in ev.iterrows():
        if i in used:
            continue
        is_lost = r["kind"] == "lost"
        rows.append({"frame": r["frame"], "y": r["y"], "x": r["x"],
                     "lost_a": r["track_a"] if is_lost else -1,
                     "lost_b": r["track_b"] if is_lost else -1,
                     "gained_a": -1 if is_lost else r["track_a"],
                     "gained_b": -1 if is_lost else r["track_b"], "border": bool(r["border"])})
    out = pd.DataFrame(rows, columns=["frame", "y", "x", "lost_a", "lost_b", "gained_a",
                                      "gained_b", "border"])
    return out.sort_values(["frame", "y", "x"], ignore_index=True)


def score(calls: pd.DataFrame, judged: pd.DataFrame) -> dict:
    """Verdict of each call from the judged call it matches (1 frame, MATCH_RADIUS px)."""
    verdict = []
    for c in calls.itertuples():
        d = np.hypot(judged["y"] - c.y, judged["x"] - c.x).to_numpy()
        ok = (d <= MATCH_RADIUS) & ((judged["frame"] - c.frame).abs().to_numpy() <= 1)
        verdict.append(judged["verdict"].to_numpy()[np.flatnonzero(ok)[np.argmin(d[ok])]]
                       if ok.any() else "")
    v = pd.Series(verdict, dtype=object)
    n = {k: int((v == k).sum()) for k in ("true", "false", "unsure")}
    judged_n = sum(n.values())
    return {"judged": judged_n, **n,
            "precision": n["true"] / max(n["true"] + n["false"], 1),
            "precision_lenient": (n["true"] + n["unsure"]) / max(judged_n, 1)}


def _run(frames):
    from segtopo.segment import segment_stack
    from segtopo.track import track

    return track(segment_stack(frames))


def sample(default: pd.DataFrame, naive: pd.DataFrame, seed: int = 12, *,
           size: bool = True) -> pd.DataFrame:
    """The calls to judge: a seeded sample of the interior default calls and of the interior
    calls only the naive baseline makes (no default call within 1 frame and 10 px);
    ``size=False``: every naive-only call."""
    rng = np.random.default_rng(seed)
    d = default[~default["border"]]
    n = naive[~naive["border"]]
    only = n[[not (((d["frame"] - c.frame).abs() <= 1)
                   & (np.hypot(d["y"] - c.y, d["x"] - c.x) <= MATCH_RADIUS)).any()
              for c in n.itertuples()]]
    if not size:
        return only
    parts = []
    for name, pool in (("default", d), ("naive only", only)):
        pick = rng.choice(len(pool), size=min(SAMPLE[name], len(pool)), replace=False)
        parts.append(pool.iloc[np.sort(pick)].assign(source=name))
    return pd.concat(parts, ignore_index=True)


def crops(picked: pd.DataFrame, raw: np.ndarray, labels: np.ndarray, out: Path, half=28,
          zoom=5):
    """One PNG per picked call: raw t-2 .. t+2 (top), with the cells outlined (bottom)."""
    from PIL import Image, ImageDraw
    from scipy import ndimage as ndi

    out.mkdir(parents=True, exist_ok=True)
    colours = [(255, 40, 40), (255, 160, 0), (0, 220, 255), (60, 255, 60)]
    n_frames = raw.shape[0]
    for i, c in enumerate(picked.itertuples()):
        y0 = int(np.clip(round(c.y) - half, 0, raw.shape[1] - 2 * half))
        x0 = int(np.clip(round(c.x) - half, 0, raw.shape[2] - 2 * half))
        sl = (slice(y0, y0 + 2 * half), slice(x0, x0 + 2 * half))
        frames = [t for t in range(c.frame - 2, c.frame + 3) if 0 <= t < n_frames]
        w = 2 * half * zoom
        sheet = Image.new("RGB", (len(frames) * (w + 4), 2 * w + 24), (0, 0, 0))
        draw = ImageDraw.Draw(sheet)
        for j, t in enumerate(frames):
            img = raw[t][sl].astype(float)
            lo, hi = np.percentile(img, (1, 99.5))
            g = (np.clip((img - lo) / max(hi - lo, 1), 0, 1) * 255).astype(np.uint8)
            rgb = np.repeat(g[..., None], 3, axis=2)
            top = np.kron(rgb, np.ones((zoom, zoom, 1), np.uint8))
            lab = np.kron(labels[t][sl], np.ones((zoom, zoom), labels.dtype))
            bot = top.copy()
            for cell, col in zip((c.lost_a, c.lost_b, c.gained_a, c.gained_b), colours,
                                 strict=True):
                if cell < 0:
                    continue
                m = lab == cell
                edge = m & ~ndi.binary_erosion(m, iterations=1)
                bot[edge] = col
            sheet.paste(Image.fromarray(top), (j * (w + 4), 24))
            sheet.paste(Image.fromarray(bot), (j * (w + 4), 24 + w))
            draw.text((j * (w + 4) + 4, 4), f"t={t}" + (" (call)" if t == c.frame else ""),
                      fill=(255, 255, 255))
        sheet.save(out / f"call{i:02d}_t{c.frame:02d}_y{round(c.y)}_x{round(c.x)}.png")


def main(argv=None):
    import tifffile

    from segtopo._atomic import write_csv
    from segtopo.topology import neighbor_pairs, vertex_pairs

    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--from", dest="src", help="a segtopo run folder of the embryo movie")
    p.add_argument("--crops", help="folder for the PNGs of the sample")
    p.add_argument("--tables", help="pickle of the run's tracks and pairs (read if present)")
    p.add_argument("--settings", action="store_true", help="score the bench_t1 settings too")
    args = p.parse_args(argv)
    t0 = time.perf_counter()
    raw = np.stack([tifffile.imread(f) for f in sorted(EMBRYO.glob("CropStack*.tif"))])
    if args.src:
        src = Path(args.src)
        tracks, t1 = pd.read_csv(src / "tracks.csv"), pd.read_csv(src / "t1.csv")
        masks = sorted(src.glob("mask*.tif"))
        labels = []
        for t, f in enumerate(masks):  # mask values are CTC labels: back to track ids
            m = tifffile.imread(f).astype(np.int64)
            lut = np.zeros(int(m.max()) + 1, np.int64)
            rows = tracks[tracks["frame"] == t]
            lut[rows["ctc_label"].to_numpy()] = rows["track_id"].to_numpy()
            labels.append(lut[m])
        labels = np.stack(labels)
    elif args.tables and Path(args.tables).is_file():
        from segtopo.track import find_t1

        tables = pd.read_pickle(args.tables)
        tracks, pairs = tables[:2]
        vertices = tables[2] if len(tables) > 2 else None
        t1, labels = find_t1(tracks, pairs, vertices=vertices), None
    else:
        res = _run(raw)
        tracks, t1, pairs, vertices = res.tracks, res.t1, res.pairs, res.vertices
        labels = None
        if args.tables:
            pd.to_pickle((tracks, pairs, vertices), args.tables)
    if labels is not None:
        parts, vparts = [], []
        for t, lab in enumerate(labels):
            pr = neighbor_pairs(lab)
            parts.append(pd.DataFrame({"frame": t, "track_a": pr["label_a"],
                                       "track_b": pr["label_b"], "contact": pr["contact"]}))
            vp = vertex_pairs(lab)
            vparts.append(pd.DataFrame({"frame": t, "track_a": vp["label_a"],
                                        "track_b": vp["label_b"]}))
        pairs = pd.concat(parts, ignore_index=True)
        vertices = pd.concat(vparts, ignore_index=True)
    default = calls_from(t1, tracks)
    naive = calls_from(naive_t1(tracks, pairs), tracks)
    if args.crops:
        if labels is None:
            raise SystemExit("--crops needs --from OUTDIR (the run's masks)")
        picked = sample(default, naive)
        write_csv(Path(args.crops) / "sample.csv", picked)
        crops(picked, raw, labels, Path(args.crops))
        print(f"wrote {len(picked)} crops to {args.crops}")
    if not BY_EYE.is_file():
        raise SystemExit(f"{BY_EYE} is absent: judge the crops and list them there")
    judged = pd.read_csv(BY_EYE)
    d_int, n_int = default[~default["border"]], naive[~naive["border"]]
    n_only = len(sample(default, naive, size=False))
    rows = []
    for name, calls, src in (("default", d_int, "default"),
                             ("naive only", n_int, "naive only")):
        s = score(calls, judged[judged["source"] == src])
        rows.append({"calls": name, **s})
    # the naive baseline: its calls shared with the defaults are judged like them, the
    # others like the naive-only sample (each part weighted by its number of calls)
    shared = len(n_int) - n_only
    est = {k: (shared * rows[0][k] + n_only * rows[1][k]) / max(len(n_int), 1)
           for k in ("precision", "precision_lenient")}
    rows[1]["calls"] = f"naive only ({n_only} of {len(n_int)} naive calls)"
    rows.append({"calls": "every contact change (naive), weighted estimate",
                 "calls_n": len(n_int), **est})
    rows[0]["calls_n"], rows[1]["calls_n"] = len(d_int), n_only
    for r in rows:
        extra = (f"{r['judged']} judged ({r['true']} true, {r['false']} false, "
                 f"{r['unsure']} unsure): " if "judged" in r else "")
        print(f"embryo, interior T1 calls, {r['calls']}: {r['calls_n']} calls, {extra}precision "
              f"{r['precision']:.2f} (lenient {r['precision_lenient']:.2f})")
    # the held-out sample of session 8: interior calls with area_jump 1.6 and without it
    # that no earlier judged call lies near, drawn after the rule was chosen on the first
    held = judged[judged["source"].str.startswith("area jump")]
    for src in ("area jump kept", "area jump removed"):
        v = held.loc[held["source"] == src, "verdict"].value_counts()
        print(f"embryo, held-out calls, {src}: {int(v.sum())} judged ({v.get('true', 0)} true, "
              f"{v.get('false', 0)} false, {v.get('unsure', 0)} unsure)")
    if args.settings:
        from segtopo.track import find_t1

        for name, kw in SETTINGS:
            if kw is not None and kw.get("vertex"):
                kw = {**{k: v for k, v in kw.items() if k != "vertex"}, "vertices": vertices}
            ev = naive_t1(tracks, pairs) if kw is None else find_t1(tracks, pairs, **kw)
            c = calls_from(ev, tracks)
            s = score(c[~c["border"]], judged)
            rows.append({"calls": name, "calls_n": int((~c["border"]).sum()), **s})
            print(f"  {name}: {rows[-1]['calls_n']} interior calls, {s['judged']} judged "
                  f"({s['true']} true, {s['false']} false, {s['unsure']} unsure): precision "
                  f"{s['precision']:.2f} (lenient {s['precision_lenient']:.2f})")
    write_csv(ROOT / "results" / "real_t1.csv", pd.DataFrame(rows))
    print(f"({time.perf_counter() - t0:.0f} s) wrote {ROOT / 'results' / 'real_t1.csv'}")


if __name__ == "__main__":
    main()
