"""The log a board should have written, from the samples its core read: the
:class:`gen.model.IntModel` replayed on them (:func:`replay_log`), the log's start found in them
(:func:`find_start`) and the check of a core restarted after a cleared fault
(:func:`restart_matches`).
"""

from gen.design import derive
from gen.model import IntModel

__all__ = ["replay_log", "find_start", "RESTART_OFFSET", "restart_matches"]


def replay_log(cfg, layout, words, *, start, targets, gain_loads=(), design=None):
    """The log entries the :class:`gen.model.IntModel` predicts for the samples a core read.

    Parameters
    ----------
    cfg : AdrcConfig
    layout : LogLayout
        The board's logger layout (channel, fields, stored formats).
    words : sequence of sequences of int
        The samples of the core's ticks from its first one (after a reset) on: one row per
        tick, one value per channel.
    start : int
        Tick (index into ``words``) that takes the START: the log's first entry.
    targets : sequence of int
    gain_loads : sequence of (tick, name, raw)
        Run-time gains: ``IntModel.load_gain(name, raw)`` before tick ``tick`` (the core's
        gain port applies a write at the next accepted tick).

    Returns
    -------
    list of dict
        One entry per tick from ``start`` to the end of ``words``, real values as the host
        decodes them (:meth:`LogLayout.decode`).
    """
    model = IntModel(cfg, derive(cfg) if design is None else design)
    loads = {}
    for tick, name, raw in gain_loads:
        loads.setdefault(tick, []).append((name, raw))
    expected = []
    for k, w in enumerate(words):
        for name, raw in loads.get(k, ()):
            model.load_gain(name, raw)
        if k == start:
            model.request_start(list(targets))
        out = model.tick(list(w))
        if k >= start:
            raw_values = {"y": w[layout.channel]}
            raw_values.update({name: out[name][layout.channel] for name in layout.names
                               if name != "y"})
            stored = layout.quantise(raw_values)
            expected.append({f.name: f.stored.to_real(stored[f.name]) for f in layout.fields})
    return expected


def find_start(layout, words, entries):
    """The tick (index into ``words``, one row per core tick) whose sample is the log's first
    y: the logged y sequence must occur exactly once in the samples (else ``ValueError``)."""
    ys = [int(e["y"]) for e in entries]
    ch = [int(w[layout.channel]) for w in words]
    hits = [k for k in range(len(ch) - len(ys) + 1) if ch[k:k + len(ys)] == ys]
    if len(hits) != 1:
        raise ValueError(f"the logged y occurs {len(hits)} times in the core's samples")
    return hits[0]


#: Conversions from the clear's period to the restarted core's first tick (see
#: :func:`restart_matches`).
RESTART_OFFSET = 2


def restart_matches(cfg, layout, words, clear_at, entries, target, gain_loads=()):
    """``[RESTART_OFFSET]`` if the post-recovery log equals the IntModel reset and started on
    conversion ``clear_at + RESTART_OFFSET``, else ``[]``.

    The board (:mod:`hdl.board`) restarts the core on the first good sample after the clear:
    with the CLEAR_FAULTS frame sent at the start of period ``clear_at`` it arrives after that
    period's sample, the next sample (``clear_at + 1``) releases the core and its first tick
    reads ``clear_at + 2``. That tick is pinned, not searched for: a restart a conversion
    early or late fails even where equal samples in a row would have matched there too.
    ``gain_loads``: as :func:`replay_log` (ticks from the restart)."""
    got = [{n: e[n] for n in layout.names} for e in entries]
    core = words[clear_at + RESTART_OFFSET:]
    try:
        start = find_start(layout, core, entries)
    except ValueError:
        return []
    core = core[:start + len(entries)]
    if replay_log(cfg, layout, core, start=start, targets=[target],
                  gain_loads=gain_loads) == got:
        return [RESTART_OFFSET]
    return []
