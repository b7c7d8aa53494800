"""Controller and observer gains (paper eqs. (11)-(13)) and the observer's linear analysis.

Internally the datapath works in *tick units*: positions in counts, velocities in counts per tick,
accelerations in counts per tick^2. With z2' = T z2 and z3' = T^2 z3, eq. (10) becomes

    z1' += z2' - l1 e,   z2' += z3' + (b T^2) u - l2 e,   z3' += -l3 e

with l1 = beta01, l2 = beta02 T, l3 = beta03 T^2, which are all dimensionless and bounded by 1.5,
so they suit a fixed-point coefficient port. The n-PD gains become kp T^2 = (wc T)^2 and
kd T^2 = 2 wc T (with kd = 2 wc / T of eq. (12) because the velocity error is in counts/tick).
"""

import math
from dataclasses import dataclass

import numpy as np

__all__ = ["PaperGains", "TickGains", "paper_gains", "tick_gains", "observer_system",
           "observer_poles", "printed_form_wo_t_limit", "l1_bounds"]


@dataclass(frozen=True)
class PaperGains:
    """The gains as the paper writes them (real numbers, SI time units).

    Attributes
    ----------
    kp : float
        eq. (11), wc**2 in 1/s**2.
    kd : float
        eq. (12), 2 wc / T: rescaled for a velocity error in counts/tick.
    beta : float
        exp(-wo T), the observer pole of the current form.
    beta01, beta02, beta03 : float
        eq. (13), the observer gains (beta02 in 1/s, beta03 in 1/s**2).
    """

    kp: float
    kd: float
    beta: float
    beta01: float
    beta02: float
    beta03: float


@dataclass(frozen=True)
class TickGains:
    """The same gains in tick units: what the datapath multiplies by (module docstring).

    Attributes
    ----------
    l1, l2, l3 : float
        Observer gains beta01, beta02 T, beta03 T**2 (dimensionless).
    kp_t, kd_t : float
        n-PD gains kp T**2 and kd T**2.
    bt2 : float
        b T**2, counts/tick**2 per volt.
    inv_bt2 : float
        1 / (b T**2), volts per count/tick**2.
    """

    l1: float
    l2: float
    l3: float
    kp_t: float
    kd_t: float
    bt2: float
    inv_bt2: float


def paper_gains(cfg):
    """The gains as the paper writes them: a :class:`PaperGains`."""
    T = cfg.period_s
    beta = math.exp(-cfg.wo * T)
    return PaperGains(
        kp=cfg.wc ** 2,                                      # eq. (11), 1/s^2
        kd=2 * cfg.wc / T,                                   # eq. (12), rescaled for counts/tick
        beta=beta,
        beta01=1 - beta ** 3,                                # eq. (13)
        beta02=(1 - beta) ** 2 * (1 + beta) * 3 / (2 * T),
        beta03=(1 - beta) ** 3 / T ** 2,
    )


def tick_gains(cfg):
    """The same gains in tick units (what the datapath multiplies by): a :class:`TickGains`."""
    g = paper_gains(cfg)
    T = cfg.period_s
    return TickGains(
        l1=g.beta01,
        l2=g.beta02 * T,
        l3=g.beta03 * T ** 2,
        kp_t=g.kp * T ** 2,
        kd_t=g.kd * T ** 2,
        bt2=cfg.b * T ** 2,              # counts/tick^2 per volt
        inv_bt2=1.0 / (cfg.b * T ** 2),  # volts per count/tick^2
    )


def _gains_vector(cfg, gains=None):
    g = tick_gains(cfg) if gains is None else gains
    return np.array([g.l1, g.l2, g.l3])


def observer_system(cfg, form=None, gains=None):
    """The observer as a linear system z(k) = M z(k-1) + Ny y(k) + Nu u(k-1).

    For the current form, y(k) is the new sample and u(k-1) the saturated output of the previous
    tick (predict with the zero-order-hold model, then correct). For the printed form (eq. (10)),
    the update at tick k uses the sample and output of tick k-1: z(k) = (A0 - L C) z(k-1) +
    L y(k-1) + B0 u(k-1); it is written here with y delayed, so Ny multiplies y(k-1).
    ``gains`` (a :class:`TickGains`, default ``tick_gains(cfg)``) supplies l1, l2 and l3.
    """
    form = cfg.observer_form if form is None else form
    L = _gains_vector(cfg, gains)
    bt2 = cfg.b * cfg.period_s ** 2
    C = np.array([[1.0, 0.0, 0.0]])
    if form == "current":
        A = np.array([[1.0, 1.0, 0.5], [0.0, 1.0, 1.0], [0.0, 0.0, 1.0]])
        B = bt2 * np.array([0.5, 1.0, 0.0])
        ILC = np.eye(3) - np.outer(L, C)
        return ILC @ A, L.copy(), ILC @ B
    A0 = np.array([[1.0, 1.0, 0.0], [0.0, 1.0, 1.0], [0.0, 0.0, 1.0]])
    B0 = bt2 * np.array([0.0, 1.0, 0.0])
    return A0 - np.outer(L, C), L.copy(), B0


def observer_poles(cfg, form=None, gains=None):
    M, _, _ = observer_system(cfg, form, gains)
    return np.linalg.eigvals(M)


def printed_form_wo_t_limit():
    """Largest wo*T for which eq. (10) as printed, with the eq. (13) gains, is stable.

    The pole radius depends on wo*T alone (the gains are functions of beta = exp(-wo T)), so the
    limit is a single number, found by bisection.
    """
    def radius(x):
        beta = math.exp(-x)
        L = np.array([1 - beta ** 3, 1.5 * (1 - beta) ** 2 * (1 + beta), (1 - beta) ** 3])
        A0 = np.array([[1.0, 1.0, 0.0], [0.0, 1.0, 1.0], [0.0, 0.0, 1.0]])
        return max(abs(np.linalg.eigvals(A0 - np.outer(L, [1.0, 0.0, 0.0]))))
    lo, hi = 1e-3, 20.0
    if radius(hi) < 1:
        return hi
    for _ in range(100):
        mid = 0.5 * (lo + hi)
        lo, hi = (mid, hi) if radius(mid) < 1 else (lo, mid)
    return lo


def l1_bounds(cfg, y_max, u_max, form=None, gains=None, max_steps=200_000):
    """Worst-case |z_j| over all input sequences with 0 <= y <= y_max and |u| <= u_max.

    For a stable linear system the peak of |z_j| is at most ||h_y,j||_1 y_max + ||h_u,j||_1 u_max
    (the l1 norms of the impulse responses), and sequences exist that approach it. This is the
    range each observer state needs; the fixed-point formats are chosen from it.
    """
    M, Ny, Nu = observer_system(cfg, form, gains)
    if max(abs(np.linalg.eigvals(M))) >= 1:
        raise ValueError("observer is unstable: no finite range exists")
    hy = Ny.copy()
    hu = Nu.copy()
    acc_y = np.abs(hy)
    acc_u = np.abs(hu)
    for _ in range(max_steps):
        hy = M @ hy
        hu = M @ hu
        acc_y += np.abs(hy)
        acc_u += np.abs(hu)
        if max(np.abs(hy).max() * y_max, np.abs(hu).max() * u_max) < 1e-9:
            break
    return acc_y * y_max + acc_u * u_max
