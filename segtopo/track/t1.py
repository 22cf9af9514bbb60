"""T1 transitions: persistent neighbour changes between tracked cells that do not divide.

Imports: the ground floor (``segtopo._columns``, ``segtopo._validate``);
never ``pipeline``, ``cli`` or ``report``.
"""

from __future__ import annotations

import numpy as np
import pandas as pd

from segtopo import _columns as C
from segtopo._validate import InputError

MIN_EDGE = 1
_QUARTET_WINDOW = 4  # frames between the loss and the gain of one exchange, at most
_PAIR_BLOCK = 4096  # neighbour pairs whose series are walked at once
BLINK = 3
AREA_JUMP = 1.6  # a change next to a cell whose area jumps this much in a frame is dropped
_JUMP_WINDOW = 1  # frames on each side of a change where a jump counts


def _check_persistence(persistence) -> int:
    try:
        k = int(persistence)
    except (TypeError, ValueError):
        raise InputError(f"persistence must be a whole number of frames >= 1, got "
                         f"{persistence!r}") from None
    if k < 1 or k != persistence:
        raise InputError(f"persistence must be a whole number of frames >= 1, got {persistence!r}")
    return k


def _check_count(value, *, name: str, least: int, unit: str) -> int:
    if isinstance(value, bool) or not isinstance(value, (int, np.integer)) or value < least:
        raise InputError(f"{name} must be a whole number of {unit} >= {least}, got {value!r}")
    return int(value)


def find_t1(tracks: pd.DataFrame, pairs: pd.DataFrame, *, persistence: int = 2,
            blink: int = BLINK, min_edge: int = MIN_EDGE,
            vertices: pd.DataFrame | None = None,
            area_jump: float | None = AREA_JUMP) -> pd.DataFrame:
    """Neighbour changes (T1 transitions) between tracked cells that do not divide.

    Parameters
    ----------
    tracks : DataFrame
        ``frame``, ``track_id``, ``parent_track_id`` (daughters carry new ids whose parent
        is the mother, the CTC convention), e.g. ``track(...).tracks``.
    pairs : DataFrame
        Neighbour pairs per frame in track ids: ``frame``, ``track_a``, ``track_b`` and,
        optionally, ``contact`` (pixels, as :func:`segtopo.topology.neighbor_pairs`).
    persistence : int
        A change counts when the new state holds in ``persistence`` consecutive observed
        frames (1 = every change counts), counting only the frames that show it (an edge,
        or the cells apart; not the undecided frames at a vertex or of a contact under
        ``min_edge``). A change back before that (flicker) cancels it;
        changes in the last ``persistence - 1`` frames of a pair's observation cannot be
        confirmed and count only as one half of an exchange whose other half is confirmed
        (below). After a division, the mother is represented by its daughters for this check.
    blink : int
        A lone change (not one half of an exchange) that the same pair undoes by a lone
        change within ``blink`` frames is dropped with it: an edge that goes out of sight
        for a few frames while no other pair meets (the 1-px membrane of a label image
        hides an edge under ~2 px). 0 = off; 3 (the default) chosen by
        ``benchmarks/bench_t1.py``.
    min_edge : int
        Hysteresis on the contact length (needs ``contact``): a pair has an edge from
        ``min_edge`` px of contact on and none at 0; a shorter contact keeps the last state,
        and a gain is dated from the first frame of the contact that grew into the edge.
        1 (the default, chosen by ``benchmarks/bench_t1.py``) = every contact is an edge.
    vertices : DataFrame, optional
        Pairs that meet at a four-cell vertex without contact, per frame, in track ids:
        ``frame``, ``track_a``, ``track_b`` (as :func:`segtopo.topology.vertex_pairs`).
        Such a pair is undecided, like a contact under ``min_edge``: it keeps its last
        state, so a loss counts once the cells are seen apart in ``persistence`` frames
        (dated from the first frame at the vertex) and a gain once they share an edge. A
        daughter's pair that starts at a vertex takes her mother's state with the other
        cell in the frame before the birth. :func:`segtopo.track.track` passes them
        (``TrackingResult.vertices``); ``benchmarks/bench_t1.py`` measured them on label
        images with a 1-px membrane.
    area_jump : float or None
        A change is dropped when one of its two cells changes area by more than
        ``area_jump`` x, or by less than 1 / ``area_jump`` x, from one frame to the next,
        into a frame within one frame of the change (needs ``area`` in ``tracks``; None =
        off). Two cells merged and parted again, a track moved onto another cell or carried
        on in one daughter all show as such jumps and persist like an exchange; a neighbour
        exchange needs none. 1.6 (the default) was chosen on the real embryo movie, where
        the calls it drops were false by eye, and on ``benchmarks/bench_t1.py``, where it
        changes nothing on true labels without rounding (README, "T1 calls on the embryo").

    Returns
    -------
    t1 : DataFrame
        Columns ``frame``, ``track_a`` < ``track_b``, ``kind`` (``"gained"`` or ``"lost"``).
        ``frame`` is the first frame of the new state, except for the two halves of one
        exchange: when the loss of (a, b) is followed within 4 frames by the gain of (c, d),
        a and b each touch c and d, and the four tracks exist from the frame before the loss
        to the gain, both are dated at the middle of the interval (rounded up), since a
        label image loses the old edge early and shows the new one late. Events are only
        recorded where both cells exist, undivided, in ``frame - 1`` and ``frame``. Sorted
        by frame, track_a, track_b.
    """
    k = _check_persistence(persistence)
    L = _check_count(min_edge, name="min_edge", least=1, unit="pixels")
    blink = _check_count(blink, name="blink", least=0, unit="frames")
    empty = pd.DataFrame({C.FRAME: pd.Series(dtype=np.int64),
                          "track_a": pd.Series(dtype=np.int64),
                          "track_b": pd.Series(dtype=np.int64),
                          "kind": pd.Series(dtype=object)})
    for name, table, cols in (("tracks", tracks, (C.FRAME, C.TRACK_ID, C.PARENT_TRACK_ID)),
                              ("pairs", pairs, (C.FRAME, "track_a", "track_b"))):
        missing = [c for c in cols if c not in table.columns]
        if missing:
            raise InputError(f"{name} lacks column(s) {', '.join(missing)}")
    if len(pairs) == 0 or len(tracks) == 0:
        return empty
    tr = tracks[[C.FRAME, C.TRACK_ID, C.PARENT_TRACK_ID]].astype(np.int64)
    first = tr.groupby(C.TRACK_ID)[C.FRAME].min()
    last = tr.groupby(C.TRACK_ID)[C.FRAME].max()
    par = tr.drop_duplicates(C.TRACK_ID).set_index(C.TRACK_ID)[C.PARENT_TRACK_ID]
    # daughters of mothers that divide: the mother's presence continues through them
    is_daughter = (par > 0) & par.isin(last.index)
    dau = par[is_daughter]
    dau = dau[first.loc[dau.index].to_numpy() == last.loc[dau.to_numpy()].to_numpy() + 1]
    top = int(max(tr[C.TRACK_ID].max(), pairs["track_b"].max(), pairs["track_a"].max())) + 1
    rep = np.zeros(top, np.int64)  # daughter -> mother
    rep[dau.index.to_numpy()] = dau.to_numpy()
    mother_last = np.zeros(top, np.int64)
    mother_last[dau.index.to_numpy()] = last.loc[dau.to_numpy()].to_numpy()
    carry = k  # the mother is carried by her daughters over the frames a change must hold

    def carried_by(track, frame):
        """Per row: the mother a daughter ``track`` carries at ``frame``, else ``track``."""
        return np.where((rep[track] > 0) & (frame <= mother_last[track] + carry),
                        rep[track], track)

    # presence: native rows, plus mother rows carried by daughters
    f = tr[C.FRAME].to_numpy()
    tid = tr[C.TRACK_ID].to_numpy()
    carried = carried_by(tid, f) != tid
    pres = pd.DataFrame({C.FRAME: np.concatenate([f, f[carried]]),
                         C.TRACK_ID: np.concatenate([tid, rep[tid[carried]]]),
                         "native": np.concatenate([np.ones(f.size, bool),
                                                   np.zeros(int(carried.sum()), bool)])})
    pres = pres.sort_values("native", ascending=False).drop_duplicates([C.FRAME, C.TRACK_ID])

    pf = pairs[C.FRAME].to_numpy(np.int64)
    pa = pairs["track_a"].to_numpy(np.int64)
    pb = pairs["track_b"].to_numpy(np.int64)
    # without contact lengths every listed pair has an edge
    pc = (pairs[C.CONTACT].to_numpy(np.int64) if C.CONTACT in pairs.columns
          else np.full(pf.size, L, np.int64))
    lo, hi = np.minimum(pa, pb), np.maximum(pa, pb)
    ever = np.unique(lo * top + hi)
    # contacts, with daughters mapped onto their mother (the longest contact of the forms)
    st_frames, st_codes, st_contact = [], [], []
    sources = [(pf, lo, hi, pc)]
    if vertices is not None and len(vertices):
        # meeting at a vertex: contact -1, undecided (a real contact of the same pair wins)
        vf = vertices[C.FRAME].to_numpy(np.int64)
        va = vertices["track_a"].to_numpy(np.int64)
        vb = vertices["track_b"].to_numpy(np.int64)
        inside = (np.maximum(va, vb) < top) & (np.minimum(va, vb) > 0)
        vf, va, vb = vf[inside], va[inside], vb[inside]
        sources.append((vf, np.minimum(va, vb), np.maximum(va, vb),
                        np.full(vf.size, -1, np.int64)))
    for sf, slo, shi, sc in sources:
        sma, smb = carried_by(slo, sf), carried_by(shi, sf)
        for x, y in ((slo, shi), (sma, shi), (slo, smb), (sma, smb)):
            ok = x != y
            st_frames.append(sf[ok])
            st_codes.append(np.minimum(x, y)[ok] * top + np.maximum(x, y)[ok])
            st_contact.append(sc[ok])
    skey = np.concatenate(st_frames) * (top * top) + np.concatenate(st_codes)
    scon = np.concatenate(st_contact)
    order = np.lexsort((-scon, skey))
    skey, scon = skey[order], scon[order]
    firsts = np.ones(skey.size, bool)
    firsts[1:] = skey[1:] != skey[:-1]
    skey, scon = skey[firsts], scon[firsts]

    # the series of each pair is independent of the others': walked in blocks of pairs, so
    # its temporaries stay bounded as the movie grows (in one go they were 17 x the pairs)
    presence = _presence(pres, top)
    blocks = [_pair_events(ever[b:b + _PAIR_BLOCK], presence, skey, scon, top, k, L,
                           (rep, mother_last))
              for b in range(0, ever.size, _PAIR_BLOCK)]
    blocks = [b for b in blocks if b is not None]
    if not blocks:
        return empty
    out = pd.concat(blocks, ignore_index=True) if len(blocks) > 1 else blocks[0]
    born = np.full(top, np.iinfo(np.int64).max, np.int64)
    born[first.index.to_numpy()] = first.to_numpy()
    gone = np.full(top, -1, np.int64)
    gone[last.index.to_numpy()] = last.to_numpy()
    out = _date_exchanges(out, pf, lo * top + hi, top, born, gone, blink)
    if area_jump is not None and C.AREA in tracks.columns:
        out = out[~_next_to_jump(out, tracks, float(area_jump), top)]
    return out.sort_values([C.FRAME, "track_a", "track_b"], ignore_index=True)


def _next_to_jump(events, tracks, jump, top):
    """Per event: True when one of its two cells jumps in area near it.

    A jump is a change of area by more than ``jump`` x (or by less than 1 / ``jump`` x)
    from one frame to the next, into a frame within ``_JUMP_WINDOW`` frames of the event's.
    Two cells merged for a frame or two, a track moved onto another cell or continued in a
    daughter show as such jumps, and a neighbour exchange does not.
    """
    s = tracks[[C.FRAME, C.TRACK_ID, C.AREA]].sort_values([C.TRACK_ID, C.FRAME])
    tid = s[C.TRACK_ID].to_numpy(np.int64)
    fr = s[C.FRAME].to_numpy(np.int64)
    area = s[C.AREA].to_numpy(float)
    step = (tid[1:] == tid[:-1]) & (fr[1:] == fr[:-1] + 1)
    ratio = area[1:] / np.maximum(area[:-1], 1.0)
    bad = step & ((ratio > jump) | (ratio * jump < 1.0))
    jumped = np.unique(fr[1:][bad] * top + tid[1:][bad])  # (frame after the jump, track)
    f = events[C.FRAME].to_numpy(np.int64)
    near = np.zeros(f.size, bool)
    for col in ("track_a", "track_b"):
        t = events[col].to_numpy(np.int64)
        for d in range(-_JUMP_WINDOW, _JUMP_WINDOW + 1):
            near |= np.isin((f + d) * top + t, jumped)
    return near


def _presence(pres: pd.DataFrame, top: int):
    """Presence rows sorted by (track, frame), and their keys ``frame * top + track`` sorted."""
    p = pres.sort_values([C.TRACK_ID, C.FRAME], kind="stable")
    track, frame = p[C.TRACK_ID].to_numpy(), p[C.FRAME].to_numpy()
    native = p["native"].to_numpy()
    key = frame * top + track
    order = np.argsort(key, kind="stable")
    return track, frame, native, key[order], native[order]


def _pair_events(ever, presence, skey, scon, top, k, L, lineage):
    """The confirmed changes of the pairs ``ever`` (sorted codes ``a * top + b``), or None."""
    p_track, p_frame, p_native, p_key, p_key_native = presence
    # series: every pair at every frame where both cells are present, by (code, frame)
    a, b = ever // top, ever % top
    lo_a = np.searchsorted(p_track, a, "left")
    n_a = np.searchsorted(p_track, a, "right") - lo_a  # the frames of a, in order
    pair = np.repeat(np.arange(ever.size), n_a)
    rows = np.arange(pair.size) - np.repeat(np.cumsum(n_a) - n_a, n_a) + lo_a[pair]
    frame = p_frame[rows]
    bkey = frame * top + b[pair]
    pos = np.minimum(np.searchsorted(p_key, bkey), max(p_key.size - 1, 0))
    both = p_key[pos] == bkey
    code = ever[pair][both]
    frame = frame[both]
    native = p_native[rows][both] & p_key_native[pos][both]
    key = frame * (top * top) + code
    pos = np.minimum(np.searchsorted(skey, key), max(skey.size - 1, 0))
    contact = np.where(skey[pos] == key, scon[pos], 0)
    n = code.size
    first_of_pair = np.ones(n, bool)
    first_of_pair[1:] = code[1:] != code[:-1]
    # hysteresis: an edge (contact >= L) or none (0); a short contact keeps the last state
    definite = np.where(contact >= L, 1, np.where(contact == 0, -1, 0))
    # a daughter's pair that starts undecided (at a vertex) takes her mother's state with
    # the other cell in the frame before the birth: a vertex there is an edge only if the
    # mother had one
    rep, mother_last = lineage
    ca, cb = code // top, code % top
    start = np.flatnonzero(first_of_pair & (definite == 0))
    if start.size:
        sa, sb, sf = ca[start], cb[start], frame[start]
        born_a = (rep[sa] > 0) & (sf == mother_last[sa] + 1)
        born_b = (rep[sb] > 0) & (sf == mother_last[sb] + 1)
        ma, mb = np.where(born_a, rep[sa], sa), np.where(born_b, rep[sb], sb)
        ok = (born_a | born_b) & (ma != mb)
        mkey = (sf - 1) * (top * top) + np.minimum(ma, mb) * top + np.maximum(ma, mb)
        pos = np.minimum(np.searchsorted(skey, mkey), max(skey.size - 1, 0))
        mc = np.where(skey[pos] == mkey, scon[pos], 0)
        definite[start[ok]] = np.where(mc >= L, 1, np.where(mc == 0, -1, 0))[ok]
    idx = np.where(definite != 0, np.arange(n), -1)
    pair_start = np.maximum.accumulate(np.where(first_of_pair, np.arange(n), 0))
    last_def = np.maximum.accumulate(idx)
    held = np.where(last_def >= pair_start, definite[np.maximum(last_def, 0)], 0)
    # runs of the held state within a pair (the undecided start of a pair is its own run)
    new_run = first_of_pair.copy()
    new_run[1:] |= held[1:] != held[:-1]
    starts = np.flatnonzero(new_run)
    # a gain is dated from the first frame of the contact that grew into the edge
    touching = contact > 0
    stretch = np.where(~touching | first_of_pair, np.arange(n), 0)
    stretch_start = np.maximum.accumulate(stretch)
    stretch_start = np.where(touching[stretch_start], stretch_start, stretch_start + 1)
    # and a loss from the first frame of the vertex contact the edge shrank into
    at_vertex = contact < 0
    vstretch = np.where(~at_vertex | first_of_pair, np.arange(n), 0)
    vstart = np.maximum.accumulate(vstretch)
    vstart = np.where(at_vertex[vstart], vstart, vstart + 1)
    before = np.maximum(starts - 1, 0)
    loss_date = np.where(first_of_pair[starts], starts,
                         np.maximum(np.minimum(vstart[before], starts), pair_start[starts]))
    run_state = held[starts]
    date = np.where(run_state > 0, np.maximum(stretch_start[starts], pair_start[starts]),
                    loss_date)
    date = np.where(first_of_pair[starts], starts, np.minimum(date, starts))
    ends = np.append(starts[1:], n)
    # every change whose new state is seen in k frames counts; undecided runs never do. Only
    # frames that show the new state count (an edge, or the cells apart): the undecided
    # frames of a run (at a vertex, or a contact under L) show neither state, so a loss
    # through a vertex needs k frames with the cells apart, not k frames from its date.
    # The last run of a pair, seen fewer than k times because the observation ends, is
    # "censored": kept only as the half of an exchange whose other half is confirmed
    # (see _date_exchanges)
    seen = np.cumsum(definite != 0)
    length = seen[ends - 1] - np.where(starts > 0, seen[starts - 1], 0)
    last_of_pair = np.append(first_of_pair[1:], True)
    confirmed = (run_state != 0) & (first_of_pair[starts] | (length >= k))
    censored = (run_state != 0) & ~confirmed & last_of_pair[ends - 1]
    keep = np.flatnonzero(confirmed | censored)
    c_code, c_state = code[starts[keep]], run_state[keep]
    change = np.zeros(keep.size, bool)
    change[1:] = (c_code[1:] == c_code[:-1]) & (c_state[1:] != c_state[:-1])
    d = date[keep]
    ok = (d > 0) & native[d] & native[np.maximum(d - 1, 0)] \
        & (frame[d] == frame[np.maximum(d - 1, 0)] + 1) & ~first_of_pair[d]
    evt = change & ok
    if not evt.any():
        return None
    out = pd.DataFrame({C.FRAME: frame[d[evt]].astype(np.int64),
                        "track_a": (c_code[evt] // top).astype(np.int64),
                        "track_b": (c_code[evt] % top).astype(np.int64),
                        "kind": np.where(c_state[evt] > 0, "gained", "lost").astype(object),
                        "censored": censored[keep][evt]})
    return out


def _date_exchanges(events: pd.DataFrame, pair_frame, pair_code, top, born, gone,
                    blink) -> pd.DataFrame:
    """Pair the loss and the gain of one exchange and date both at the middle of its vertex.

    In a label image the old edge vanishes while it is still about a pixel long, and the
    new one shows only once it is 1-2 px long: the loss of (a, b) is seen early, the gain
    of (c, d) late. When a gain follows a loss within ``_QUARTET_WINDOW`` frames and the
    four cells form the quartet of a T1 (a and b each touch c and d in the frame of the
    gain, and all four tracks exist from the frame before the loss to the gain: a daughter
    born in between belongs to another event), both are dated at the middle of the
    interval. A ``censored`` event (its new state reaches the end of the pair's observation
    before it could hold ``persistence`` frames) is kept only when paired with a confirmed
    one: the other half of the exchange stands for the frames that were not observed.
    A lone change (no other half) undone by a lone change of the same pair within ``blink``
    frames is dropped with it. ``born`` / ``gone``: first and last frame of each track id.
    """
    events = events.reset_index(drop=True)
    censored = events["censored"].to_numpy()
    g, l_ = _exchange_pairs(events, pair_frame, pair_code, top, born, gone)
    out = events.drop(columns="censored")
    paired = np.zeros(len(out), bool)
    paired[g] = paired[l_] = True
    keep = ~censored | paired
    if blink:
        # a lone loss undone by a lone gain of the same pair within `blink` frames (or the
        # reverse): the edge went out of sight (or came into it) while no one else met
        o = out.assign(_p=paired, _i=np.arange(len(out))).sort_values(
            ["track_a", "track_b", C.FRAME], kind="stable")
        same = (o["track_a"].to_numpy()[1:] == o["track_a"].to_numpy()[:-1]) & (
            o["track_b"].to_numpy()[1:] == o["track_b"].to_numpy()[:-1])
        lone = ~o["_p"].to_numpy() & ~censored[o["_i"].to_numpy()]
        close = np.diff(o[C.FRAME].to_numpy()) <= blink
        opp = o["kind"].to_numpy()[1:] != o["kind"].to_numpy()[:-1]
        hit = same & lone[1:] & lone[:-1] & close & opp
        idx = o["_i"].to_numpy()
        keep[idx[1:][hit]] = False
        keep[idx[:-1][hit]] = False
    frame = out[C.FRAME].to_numpy().copy()
    frame[g] = frame[l_] = (frame[g] + frame[l_] + 1) // 2
    out[C.FRAME] = frame
    return out[keep].reset_index(drop=True)


def _exchange_pairs(events, pair_frame, pair_code, top, born, gone):
    """The exchanges among ``events``: positions of their gain rows and of their loss rows.

    One loss per gain and one gain per loss, the closest in time first (then earlier rows).
    """
    known = np.unique(pair_frame * (top * top) + pair_code)

    def touch(fg, x, y):
        key = fg * (top * top) + np.minimum(x, y) * top + np.maximum(x, y)
        pos = np.minimum(np.searchsorted(known, key), known.size - 1)
        return known[pos] == key

    frame = events[C.FRAME].to_numpy()
    ta, tb = events["track_a"].to_numpy(), events["track_b"].to_numpy()
    cens = events["censored"].to_numpy()
    gained = (events["kind"] == "gained").to_numpy()
    gi = np.flatnonzero(gained)
    li = np.flatnonzero(~gained)
    li = li[np.argsort(frame[li], kind="stable")]
    lf = frame[li]
    # every gain with every loss of the same or one of the _QUARTET_WINDOW frames before,
    # kept only when the four cells form a quartet (built per offset, with numpy)
    parts = []
    for dt in range(_QUARTET_WINDOW + 1):
        lo = np.searchsorted(lf, frame[gi] - dt, "left")
        n = np.searchsorted(lf, frame[gi] - dt, "right") - lo
        g = np.repeat(gi, n)
        l_ = li[np.repeat(lo, n) + np.arange(n.sum()) - np.repeat(np.cumsum(n) - n, n)]
        a, b, c, d = ta[l_], tb[l_], ta[g], tb[g]
        fg = frame[g]
        fl = fg - dt
        ok = ((a != c) & (a != d) & (b != c) & (b != d) & ~(cens[g] & cens[l_])
              & (born[c] < fl) & (born[d] < fl) & (gone[a] >= fg) & (gone[b] >= fg))
        g, l_, a, b, c, d, fg = g[ok], l_[ok], a[ok], b[ok], c[ok], d[ok], fg[ok]
        ok = touch(fg, a, c) & touch(fg, a, d) & touch(fg, b, c) & touch(fg, b, d)
        parts.append(np.stack([np.full(int(ok.sum()), dt), g[ok], l_[ok]]))
    dt, g, l_ = np.concatenate(parts, axis=1)
    order = np.lexsort((l_, g, dt))
    g, l_ = g[order], l_[order]
    first = np.sort(np.unique(g, return_index=True)[1])
    g, l_ = g[first], l_[first]
    first = np.sort(np.unique(l_, return_index=True)[1])
    return g[first], l_[first]
