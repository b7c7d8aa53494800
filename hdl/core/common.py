"""Small register and logic helpers the engine's stages share."""


from amaranth.hdl import Const, Mux, Signal

from gen.design import Coefs

__all__ = ["GAIN_NAMES", "later_reg"]

#: The coefficients a run-time gain port can overwrite, by index (raw values, each in its
#: format ``getattr(design.coefs, name).fmt``, which stays fixed): the fields of
#: :class:`gen.design.Coefs`, in their order.
GAIN_NAMES = Coefs.names()


def later_reg(m, value, name):
    """``value`` one cycle later (a register named ``name``)."""
    reg = Signal(value.shape(), name=name, reset_less=True)
    m.d.sync += reg.eq(value)
    return reg


def _any(terms):
    """OR of ``terms`` as a balanced tree (a chain of ORs would stay a chain of LUTs)."""
    level = list(terms) or [Const(0, 1)]
    while len(level) > 1:
        level = [level[k] | level[k + 1] if k + 1 < len(level) else level[k]
                 for k in range(0, len(level), 2)]
    return level[0]


def _const_mux(values, index):
    """``values[index]`` as a tree of ``Mux``: continuous assignments in the Verilog. (As an
    ``Array`` Amaranth emits an ``always @*`` case, which Icarus never evaluates when the index
    keeps its initial value; the tf table's index does while every maneuver is short.)"""
    level, bit = list(values), 0
    while len(level) > 1:
        level = [Mux(index[bit], level[k + 1], level[k]) if k + 1 < len(level) else level[k]
                 for k in range(0, len(level), 2)]
        bit += 1
    return level[0]
