"""The paper's performance metrics: settling time and absolute steady-state error per maneuver.

Section VI of the paper scores each maneuver of the manipulator like this:

* steady state is detected by the *moving variance* of the response: the system has entered
  steady state when the variance of a window of 200 samples falls below 200 ADC counts^2;
* the steady-state value is the mean of the response from the time steady state is entered to
  the start of the next maneuver;
* the settling time of an actuator is the time from the initiation of the maneuver to the time
  the response has entered, and remained within, +-30 um of that steady-state value; the
  maneuver's settling time is the largest of its actuators';
* the absolute steady-state error of an actuator is |steady-state value - target|.

The functions here take plain numpy arrays (ticks x channels, in ADC counts), so the same code
scores RTL runs, floating-point runs, board logs and synthetic data. Times are in ms, errors in
um (via the sensor gain), samples and thresholds in counts.

Choices the paper leaves open, made here:

* The moving variance is the population variance of the window (divide by the window
  length). At 200 samples it differs from the sample variance by 0.5 %.
* "Entered steady state" is the first sample of the first window (lying wholly inside the
  maneuver) whose variance is below the threshold (strictly), the literal reading of the paper
  (``entry_rule="first"``). A response that does not move for a whole window after the maneuver
  starts is then called steady at the start; its steady-state value is the mean of the whole
  segment, and the maneuver usually comes out not settled. ``entry_rule="last"`` instead takes
  the start of the final run of quiet windows, i.e. steady state "entered and remained".
* "Within +-30 um" is inclusive: |x - steady value| <= band.
* Settling is judged up to the end of the maneuver's segment: a response whose last sample is
  out of the band has not settled.
* A maneuver is *settled* only if every channel has a steady state and ends within its band;
  otherwise its settling time is ``None`` (never a stand-in number) and it is left out of the
  statistics, which also report the settled fraction.
* The statistics' standard deviation is the sample standard deviation (``ddof=1``): the
  maneuvers of a Monte-Carlo run are a sample of all possible maneuvers, and sigma estimates
  the spread of that population.
"""


import numpy as np

from gen.checks import check_int, check_real
from gen.config import AdrcConfig

__all__ = [
    "DEFAULT_TICK_US",
    "DEFAULT_WINDOW_SAMPLES",
    "DEFAULT_VARIANCE_THRESHOLD_COUNTS2",
    "DEFAULT_BAND_UM",
    "DEFAULT_SENSOR_GAIN_COUNTS_PER_UM",
    "moving_variance",
    "steady_state",
    "settling_index",
    "evaluate_maneuvers",
    "summarize",
]

# The tick period and the sensor gain have their home in the controller's configuration. The
# closed-loop callers (sim.cosim.score, sim.experiments.analysis) pass their cfg's values; these
# defaults, for synthetic data and board logs, are gen.config's defaults, never a second copy.
_CONTROLLER_DEFAULTS = AdrcConfig()
#: Control tick period: ``AdrcConfig().period_s`` in us (paper Table III, T = 48 us).
DEFAULT_TICK_US = _CONTROLLER_DEFAULTS.period_s * 1e6
#: Moving-variance window (paper section VI).
DEFAULT_WINDOW_SAMPLES = 200
#: Moving-variance threshold for steady state (paper section VI, "200 ADC counts").
DEFAULT_VARIANCE_THRESHOLD_COUNTS2 = 200.0
#: Half-width of the settling band around the steady-state value (paper section VI).
DEFAULT_BAND_UM = 30.0
#: Sensor gain assumed for the simulation: ``AdrcConfig().sensor_gain_counts_per_um`` (paper
#: Table I, 5.46 counts/um); the measured one is 5.43.
DEFAULT_SENSOR_GAIN_COUNTS_PER_UM = _CONTROLLER_DEFAULTS.sensor_gain_counts_per_um

_ENTRY_RULES = ("first", "last")


def _check_window(window_samples):
    return int(check_int("window_samples", window_samples, 2))


def _check_positive(name, value):
    return float(check_real(name, value, 0, low_open=True))


def _check_entry_rule(entry_rule):
    if entry_rule not in _ENTRY_RULES:
        raise ValueError(f"entry_rule must be one of {_ENTRY_RULES}, got {entry_rule!r}")
    return entry_rule


def _as_series(x, name):
    x = np.asarray(x, dtype=np.float64)
    if x.ndim != 1:
        raise ValueError(f"{name} must be one-dimensional, got shape {x.shape}")
    if not np.all(np.isfinite(x)):
        raise ValueError(f"{name} must be finite, got {np.count_nonzero(~np.isfinite(x))} "
                         f"non-finite samples")
    return x


def moving_variance(x_counts, window_samples=DEFAULT_WINDOW_SAMPLES):
    """Population variance of every window of ``window_samples`` consecutive samples.

    Parameters
    ----------
    x_counts : array_like, shape (n,)
        One channel's response in counts.
    window_samples : int
        Window length, >= 2.

    Returns
    -------
    numpy.ndarray, shape (max(n - window_samples + 1, 0),)
        Element ``i`` is the variance (in counts^2) of ``x_counts[i:i + window_samples]``.
    """
    w = _check_window(window_samples)
    x = _as_series(x_counts, "x_counts")
    if len(x) < w:
        return np.empty(0)
    # Centre first: the running sums of squares then stay small next to the variances we
    # compare with a threshold of a few hundred counts^2, and E[x^2] - E[x]^2 loses little.
    d = x - x.mean()
    s1 = np.concatenate(([0.0], np.cumsum(d)))
    s2 = np.concatenate(([0.0], np.cumsum(d * d)))
    mean = (s1[w:] - s1[:-w]) / w
    var = (s2[w:] - s2[:-w]) / w - mean * mean
    # Rounding can take a zero variance a hair below zero.
    return np.maximum(var, 0.0)


def steady_state(x_counts, window_samples=DEFAULT_WINDOW_SAMPLES,
                 variance_threshold_counts2=DEFAULT_VARIANCE_THRESHOLD_COUNTS2,
                 entry_rule="first"):
    """Find where one channel of one maneuver enters steady state, and its steady value.

    Parameters
    ----------
    x_counts : array_like, shape (n,)
        The channel's response over the maneuver's segment (maneuver start to the next
        maneuver's start), in counts.
    window_samples : int
        Moving-variance window, >= 2.
    variance_threshold_counts2 : float
        Steady state when the window's variance is strictly below this, counts^2.
    entry_rule : {"first", "last"}
        ``"first"``: the first quiet window (the paper's rule). ``"last"``: the first window of
        the final run of quiet windows (steady state entered and remained).

    Returns
    -------
    entry_index : int or None
        Index into ``x_counts`` of the first sample of the entry window; ``None`` if no window
        is quiet (or the segment is shorter than one window).
    value_counts : float or None
        Mean of ``x_counts[entry_index:]``; ``None`` with ``entry_index``.
    """
    _check_window(window_samples)
    threshold = _check_positive("variance_threshold_counts2", variance_threshold_counts2)
    _check_entry_rule(entry_rule)
    x = _as_series(x_counts, "x_counts")
    quiet = moving_variance(x, window_samples) < threshold
    if not quiet.any():
        return None, None
    if entry_rule == "first":
        entry = int(np.argmax(quiet))
    else:
        noisy = np.flatnonzero(~quiet)
        if len(noisy) and noisy[-1] == len(quiet) - 1:
            return None, None   # the last window is not quiet: never remained steady
        entry = 0 if len(noisy) == 0 else int(noisy[-1]) + 1
    return entry, float(x[entry:].mean())


def settling_index(x_counts, value_counts, band_counts):
    """First sample from which the response stays within ``value +- band`` to the end.

    Parameters
    ----------
    x_counts : array_like, shape (n,)
        The channel's response over the maneuver's segment, counts.
    value_counts : float
        Centre of the band (the steady-state value), counts.
    band_counts : float
        Half-width of the band, counts (inclusive).

    Returns
    -------
    int or None
        Index of the first sample of the final in-band stretch; ``None`` if the last sample is
        outside the band.
    """
    band = _check_positive("band_counts", band_counts)
    x = _as_series(x_counts, "x_counts")
    outside = np.flatnonzero(np.abs(x - value_counts) > band)
    if len(outside) == 0:
        return 0
    last = int(outside[-1])
    return None if last == len(x) - 1 else last + 1


def _as_response(response_counts):
    r = np.asarray(response_counts, dtype=np.float64)
    if r.ndim == 1:
        r = r[:, None]
    if r.ndim != 2 or r.shape[0] == 0 or r.shape[1] == 0:
        raise ValueError(f"response_counts must have shape (ticks,) or (ticks, channels) with "
                         f"at least one of each, got shape {np.shape(response_counts)}")
    if not np.all(np.isfinite(r)):
        raise ValueError(f"response_counts must be finite, got "
                         f"{np.count_nonzero(~np.isfinite(r))} non-finite samples")
    return r


def evaluate_maneuvers(response_counts, start_ticks, targets_counts, *,
                       tick_us=DEFAULT_TICK_US,
                       window_samples=DEFAULT_WINDOW_SAMPLES,
                       variance_threshold_counts2=DEFAULT_VARIANCE_THRESHOLD_COUNTS2,
                       band_um=DEFAULT_BAND_UM,
                       sensor_gain_counts_per_um=DEFAULT_SENSOR_GAIN_COUNTS_PER_UM,
                       entry_rule="first"):
    """Split a run into maneuvers and score each one as in the paper's section VI.

    Maneuver ``k`` runs from ``start_ticks[k]`` up to (not including) ``start_ticks[k + 1]``;
    the last one runs to the end of the record.

    Parameters
    ----------
    response_counts : array_like, shape (ticks,) or (ticks, channels)
        Measured (or simulated) positions in counts, one row per control tick.
    start_ticks : sequence of int
        Tick index at which each maneuver is initiated; strictly increasing, within the
        record.
    targets_counts : array_like, shape (maneuvers,) or (maneuvers, channels)
        Target position of each maneuver and channel, counts.
    tick_us : float
        Control tick period, us.
    window_samples : int
        Moving-variance window, >= 2.
    variance_threshold_counts2 : float
        Steady-state variance threshold, counts^2.
    band_um : float
        Half-width of the settling band around the steady-state value, um.
    sensor_gain_counts_per_um : float
        Converts the band to counts and the errors to um.
    entry_rule : {"first", "last"}
        See :func:`steady_state`.

    Returns
    -------
    list of dict
        One dict per maneuver with ``index``, ``start_tick``, ``end_tick`` (exclusive),
        ``targets_counts`` (list), ``steady_entry_tick`` (absolute tick or ``None`` per
        channel), ``steady_value_counts`` (float or ``None`` per channel),
        ``channel_settling_ms`` (float or ``None`` per channel), ``settling_ms`` (largest of
        the channels', or ``None`` if not settled), ``ess_um`` (list of
        |steady value - target| in um, ``None`` for a channel without steady state) and
        ``settled`` (bool).

    Raises
    ------
    ValueError
        For a parameter out of range or inconsistent shapes; the message names the parameter.
    """
    tick_us = _check_positive("tick_us", tick_us)
    _check_window(window_samples)
    _check_positive("variance_threshold_counts2", variance_threshold_counts2)
    band_um = _check_positive("band_um", band_um)
    gain = _check_positive("sensor_gain_counts_per_um", sensor_gain_counts_per_um)
    _check_entry_rule(entry_rule)
    response = _as_response(response_counts)
    n_ticks, n_channels = response.shape

    starts = np.asarray(start_ticks)
    if starts.ndim != 1 or len(starts) == 0 or not np.issubdtype(starts.dtype, np.integer):
        raise ValueError(f"start_ticks must be a non-empty sequence of integers, got "
                         f"{start_ticks!r}")
    if starts[0] < 0 or starts[-1] >= n_ticks:
        raise ValueError(f"start_ticks must lie in [0, {n_ticks - 1}] (the record's ticks), "
                         f"got {int(starts[0])} .. {int(starts[-1])}")
    if np.any(np.diff(starts) <= 0):
        raise ValueError("start_ticks must be strictly increasing")

    targets = np.asarray(targets_counts, dtype=np.float64)
    if targets.ndim == 1 and n_channels == 1:
        targets = targets[:, None]
    if targets.shape != (len(starts), n_channels):
        raise ValueError(f"targets_counts must have shape ({len(starts)}, {n_channels}) "
                         f"(maneuvers, channels), got {np.shape(targets_counts)}")

    band_counts = band_um * gain
    ends = list(starts[1:]) + [n_ticks]
    maneuvers = []
    for k, (start, end) in enumerate(zip(starts.tolist(), [int(e) for e in ends])):
        entry_ticks, values, settle_ms, ess_um = [], [], [], []
        for ch in range(n_channels):
            segment = response[start:end, ch]
            entry, value = steady_state(segment, window_samples, variance_threshold_counts2,
                                        entry_rule)
            if entry is None:
                entry_ticks.append(None)
                values.append(None)
                settle_ms.append(None)
                ess_um.append(None)
                continue
            entry_ticks.append(start + entry)
            values.append(value)
            ess_um.append(abs(value - targets[k, ch]) / gain)
            index = settling_index(segment, value, band_counts)
            # Ticks from the initiation to the first sample of the final in-band stretch.
            settle_ms.append(None if index is None else index * tick_us / 1000.0)
        settled = all(t is not None for t in settle_ms)
        maneuvers.append({
            "index": k,
            "start_tick": start,
            "end_tick": end,
            "targets_counts": targets[k].tolist(),
            "steady_entry_tick": entry_ticks,
            "steady_value_counts": values,
            "channel_settling_ms": settle_ms,
            "settling_ms": max(settle_ms) if settled else None,
            "ess_um": ess_um,
            "settled": settled,
        })
    return maneuvers


def _stats(values):
    v = np.asarray(values, dtype=np.float64)
    if len(v) == 0:
        return {"mean": None, "max": None, "min": None, "std": None, "n": 0}
    return {
        "mean": float(v.mean()),
        "max": float(v.max()),
        "min": float(v.min()),
        # Sample standard deviation (see the module docstring); undefined for one value.
        "std": float(v.std(ddof=1)) if len(v) > 1 else None,
        "n": len(v),
    }


def summarize(maneuvers):
    """Statistics of settled maneuvers as in the paper's Tables IV and V.

    Parameters
    ----------
    maneuvers : list of dict
        Output of :func:`evaluate_maneuvers` (possibly concatenated from several runs with
        the same number of channels).

    Returns
    -------
    dict
        ``n_maneuvers``, ``n_settled``, ``settled_fraction`` (``None`` for no maneuvers),
        ``settling_ms`` and ``ess_um`` (a list, one per channel), each a dict with ``mean``,
        ``max``, ``min``, ``std`` (sample standard deviation, ``ddof=1``; ``None`` for fewer
        than two values) and ``n``. Only settled maneuvers enter the statistics, so every
        figure describes the same set of maneuvers.

    Raises
    ------
    ValueError
        If the maneuvers do not all have the same number of channels.
    """
    channel_counts = {len(m["ess_um"]) for m in maneuvers}
    if len(channel_counts) > 1:
        raise ValueError(f"maneuvers must all have the same number of channels, got "
                         f"{sorted(channel_counts)}")
    n_channels = channel_counts.pop() if channel_counts else 0
    settled = [m for m in maneuvers if m["settled"]]
    return {
        "n_maneuvers": len(maneuvers),
        "n_settled": len(settled),
        "settled_fraction": len(settled) / len(maneuvers) if maneuvers else None,
        "settling_ms": _stats([m["settling_ms"] for m in settled]),
        "ess_um": [_stats([m["ess_um"][ch] for m in settled]) for ch in range(n_channels)],
    }
