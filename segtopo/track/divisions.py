"""Divisions t -> t+1: a mother whose area two neighbouring new cells take over.

Imports: the ground floor (``segtopo._columns``) only; never ``pipeline``, ``cli`` or ``report``.
"""

from __future__ import annotations

import numpy as np

from segtopo import _columns as C

_SLIVER_SISTER_IOU = 0.8  # a daughter seen as an edge sliver needs a sister with a lower IoU
# a mother at the image edge whose two daughters lie (jointly) this much inside her is judged
# by the daughters' own part of her: a rounded (mitotic) mother there is cut by the view and
# her daughters fill only part of her (0.45 against 0.87 inside the view, on the synthetic
# movies with rounding), so they need cover only half of ``coverage`` of her, and each
# holds its share of the daughters' part
_WITHIN = 0.9


def _find_divisions(prev, cur, ia, ib, inter, area_prev, match_prev, new_mask, coverage, inside,
                    min_fraction, min_gain, min_score, balance=0.0):
    """Divisions t -> t+1 among the new cells of t+1; returns (m, da, db, coverage) tuples.

    Candidates are (mother m, new cell b) overlaps where b holds >= ``min_fraction`` of m
    and lies >= ``inside`` in m; the sister a is m's continuation or another new cell,
    a neighbour of b, holding >= ``min_fraction`` of m too; a and b together cover >=
    ``coverage`` of m; for m at the image edge with both daughters >= ``_WITHIN`` inside
    it, half of ``coverage``, and the daughters' shares are of their joint part of m (a
    rounded mother cut by the view). A division must explain the mother better than its plain link:
    the IoU of m with the union of a and b must exceed the IoU of m with its continuation
    (so a neighbour's continuation with a new cell nibbling at it is no division).
    Candidates are ranked by that union IoU and taken greedily, each cell in one division
    at most. The loops run over these few candidates only, never over all cells.
    """
    frac_m = inter / area_prev[ia]
    frac_in = inter / cur.area[ib]
    # IoU of every cell at t with its continuation (0 when it has none)
    link_iou = np.zeros(prev.n + 1)
    own = match_prev[ia] == ib
    link_iou[ia[own]] = inter[own] / (area_prev[ia[own]] + cur.area[ib[own]] - inter[own])
    is_new = np.concatenate([[False], new_mask])
    # a daughter holds a share of the mother and lies partly inside it; at the image edge a
    # daughter may show only a sliver, then it must lie mostly inside the mother
    border_cur = np.concatenate([[False], cur.cells[C.IS_BORDER].to_numpy(bool)])
    border_prev = np.concatenate([[False], prev.cells[C.IS_BORDER].to_numpy(bool)])
    fits = ((frac_m >= min_fraction) & (frac_in >= inside)) | (
        border_prev[ia] & ((border_cur[ib] & (frac_in >= 0.5)) | (frac_in >= _WITHIN))
    )
    sel = is_new[ib] & fits
    if not sel.any():
        return []
    # every overlap (m, x) with x a possible sister: new, or m's own continuation
    sis = ((is_new[ib]) | (match_prev[ia] == ib)) & fits & np.isin(ia, ia[sel])
    sis_idx = np.flatnonzero(sis)
    by_mother = {}
    for k in sis_idx.tolist():
        by_mother.setdefault(int(ia[k]), []).append(k)
    width = cur.n + 1
    pa, pb, _ = cur.pair_set
    pair_codes = np.sort(np.minimum(pa, pb) * width + np.maximum(pa, pb))

    def touching(x, y):
        code = min(x, y) * width + max(x, y)
        k = np.searchsorted(pair_codes, code)
        return k < pair_codes.size and pair_codes[k] == code

    cands = []
    for kb in np.flatnonzero(sel).tolist():
        m, b = int(ia[kb]), int(ib[kb])
        for ka in by_mother.get(m, []):
            a = int(ib[ka])
            if a == b or (is_new[a] and a < b):  # each new-new pair once
                continue
            if not touching(a, b):
                continue
            cov = frac_m[ka] + frac_m[kb]
            low = min(frac_m[ka], frac_m[kb])  # the smaller daughter's share of the mother
            joint = inter[ka] + inter[kb]
            if border_prev[m] and joint >= _WITHIN * (cur.area[a] + cur.area[b]):
                if cov < 0.5 * coverage:
                    continue
                low = max(low, min(inter[ka], inter[kb]) / joint)
            elif cov < coverage:
                continue
            if not (border_cur[a] or border_cur[b]) and (
                min(cur.area[a], cur.area[b]) < balance * max(cur.area[a], cur.area[b])
            ):
                continue  # daughters in view are of comparable size
            if low < min_fraction and (
                not (border_cur[a] and border_cur[b])
                or max(inter[ka] / (area_prev[m] + cur.area[a] - inter[ka]),
                       inter[kb] / (area_prev[m] + cur.area[b] - inter[kb])) >= _SLIVER_SISTER_IOU
            ):
                continue  # a sliver daughter: a neighbour's piece coming into view
            both = inter[ka] + inter[kb]
            score = both / (area_prev[m] + cur.area[a] + cur.area[b] - both)
            gain = score - link_iou[m]
            if gain >= min_gain and score >= (0.75 * min_score if border_prev[m] else min_score):
                cands.append((score, cov, m, a, b))
    cands.sort(key=lambda c: (-c[0], -c[1], c[2], c[3], c[4]))
    used_m, used_c, out = set(), set(), []
    for _, cov, m, a, b in cands:
        if m in used_m or a in used_c or b in used_c:
            continue
        used_m.add(m)
        used_c.update((a, b))
        out.append((m, a, b, cov))
    return out
