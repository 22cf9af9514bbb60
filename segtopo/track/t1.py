"""T1 transitions: persistent neighbour changes between tracked cells that do not divide.

Imports: the ground floor (``segtopo._columns``, ``segtopo._validate``);
never ``pipeline``, ``cli`` or ``report``.
"""

from __future__ import annotations

import numpy as np
import pandas as pd

from segtopo import _columns as C
from segtopo._validate import InputError


def _check_persistence(persistence) -> int:
    try:
        k = int(persistence)
    except (TypeError, ValueError):
        raise InputError(f"persistence must be a whole number of frames >= 1, got "
                         f"{persistence!r}") from None
    if k < 1 or k != persistence:
        raise InputError(f"persistence must be a whole number of frames >= 1, got {persistence!r}")
    return k


def find_t1(tracks: pd.DataFrame, pairs: pd.DataFrame, *, persistence: int = 2) -> pd.DataFrame:
    """Neighbour changes (T1 transitions) between tracked cells that do not divide.

    Parameters
    ----------
    tracks : DataFrame
        ``frame``, ``track_id``, ``parent_track_id`` (daughters carry new ids whose parent
        is the mother, the CTC convention), e.g. ``track(...).tracks``.
    pairs : DataFrame
        Neighbour pairs per frame in track ids: ``frame``, ``track_a``, ``track_b``.
    persistence : int
        A change counts when the new state holds in ``persistence`` consecutive observed
        frames (1 = every change counts). A change back before that (flicker) cancels it;
        changes in the last ``persistence - 1`` frames of a pair's observation cannot be
        confirmed and are not counted. After a division, the mother is represented by its
        daughters for this check (one generation).

    Returns
    -------
    t1 : DataFrame
        Columns ``frame`` (first frame of the new state), ``track_a`` < ``track_b``,
        ``kind`` (``"gained"`` or ``"lost"``). Events are only recorded where both cells
        exist, undivided, in ``frame - 1`` and ``frame``. Sorted by frame, track_a, track_b.
    """
    k = _check_persistence(persistence)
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
    top = int(tr[C.TRACK_ID].max()) + 1
    rep = np.zeros(top, np.int64)  # daughter -> mother
    rep[dau.index.to_numpy()] = dau.to_numpy()
    mother_last = np.zeros(top, np.int64)
    mother_last[dau.index.to_numpy()] = last.loc[dau.to_numpy()].to_numpy()

    # presence: native rows, plus mother rows carried by daughters for k frames
    f = tr[C.FRAME].to_numpy()
    tid = tr[C.TRACK_ID].to_numpy()
    carried = (rep[tid] > 0) & (f <= mother_last[tid] + k)
    pres = pd.DataFrame({C.FRAME: np.concatenate([f, f[carried]]),
                         C.TRACK_ID: np.concatenate([tid, rep[tid[carried]]]),
                         "native": np.concatenate([np.ones(f.size, bool),
                                                   np.zeros(int(carried.sum()), bool)])})
    pres = pres.sort_values("native", ascending=False).drop_duplicates([C.FRAME, C.TRACK_ID])

    pf = pairs[C.FRAME].to_numpy(np.int64)
    pa = pairs["track_a"].to_numpy(np.int64)
    pb = pairs["track_b"].to_numpy(np.int64)
    lo, hi = np.minimum(pa, pb), np.maximum(pa, pb)
    ever = np.unique(lo * top + hi)
    # states, with daughters mapped onto their mother (within k frames of the division)
    ma = np.where((rep[lo] > 0) & (pf <= mother_last[lo] + k), rep[lo], lo)
    mb = np.where((rep[hi] > 0) & (pf <= mother_last[hi] + k), rep[hi], hi)
    st_frames, st_codes = [pf], [lo * top + hi]
    for x, y in ((ma, hi), (lo, mb), (ma, mb)):
        ok = x != y
        st_frames.append(pf[ok])
        st_codes.append(np.minimum(x, y)[ok] * top + np.maximum(x, y)[ok])
    state_keys = np.unique(np.concatenate(st_frames) * (top * top) + np.concatenate(st_codes))

    # series: every ever-pair at every frame where both cells are present
    ev = pd.DataFrame({"a": ever // top, "b": ever % top, "code": ever})
    pr = pres.rename(columns={C.TRACK_ID: "a", "native": "na"})
    s = ev.merge(pr, on="a")
    s = s.merge(pres.rename(columns={C.TRACK_ID: "b", "native": "nb"}), on=["b", C.FRAME])
    s = s.sort_values(["code", C.FRAME], kind="stable").reset_index(drop=True)
    code = s["code"].to_numpy()
    frame = s[C.FRAME].to_numpy()
    native = (s["na"] & s["nb"]).to_numpy()
    key = frame * (top * top) + code
    pos = np.searchsorted(state_keys, key)
    state = (pos < state_keys.size) & (state_keys[np.minimum(pos, state_keys.size - 1)] == key)
    # runs of equal state within a pair
    new_run = np.ones(code.size, bool)
    new_run[1:] = (code[1:] != code[:-1]) | (state[1:] != state[:-1])
    first_of_pair = np.ones(code.size, bool)
    first_of_pair[1:] = code[1:] != code[:-1]
    run_id = np.cumsum(new_run) - 1
    starts = np.flatnonzero(new_run)
    length = np.bincount(run_id)
    run_code, run_state, run_frame = code[starts], state[starts], frame[starts]
    run_first = first_of_pair[starts]
    # a transition into a run is countable when both cells exist natively on both sides
    ok_tr = np.zeros(starts.size, bool)
    s1 = starts[starts > 0]
    ok_tr[starts > 0] = (native[s1] & native[s1 - 1] & (frame[s1] == frame[s1 - 1] + 1)
                         & (code[s1] == code[s1 - 1]))
    confirmed = run_first | (length >= k)
    idx = np.flatnonzero(confirmed)
    c_code, c_state, c_frame, c_ok = run_code[idx], run_state[idx], run_frame[idx], ok_tr[idx]
    change = np.zeros(idx.size, bool)
    change[1:] = (c_code[1:] == c_code[:-1]) & (c_state[1:] != c_state[:-1])
    evt = change & c_ok
    if not evt.any():
        return empty
    out = pd.DataFrame({C.FRAME: c_frame[evt].astype(np.int64),
                        "track_a": (c_code[evt] // top).astype(np.int64),
                        "track_b": (c_code[evt] % top).astype(np.int64),
                        "kind": np.where(c_state[evt], "gained", "lost").astype(object)})
    return out.sort_values([C.FRAME, "track_a", "track_b"], ignore_index=True)
