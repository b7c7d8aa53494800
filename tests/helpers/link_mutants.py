"""Deliberately broken frame parsers shared by the formal and the fuzz tests: each must be
caught (the proof and the fuzz are not vacuous)."""

from hdl.io.link import FrameParser


class DropInCheckParser(FrameParser):
    """The parser before the fix of issue 11: a byte arriving in the CHECK state (the cycle
    after a frame's last byte) is ignored and not counted."""

    def elaborate(self, platform):
        m = super().elaborate(platform)
        # The FSM's state register and codes, from the module's record of its FSM (Amaranth
        # keeps it for Fragment.find_generated); a later assignment in the same domain takes
        # priority over the FSM's, so this restores "CHECK always goes to HUNT, uncounted".
        fsm = m._generated["fsm"]
        state = fsm._data["signal"]
        with m.If((state == fsm.encoding["CHECK"]) & self.rx.valid):
            m.d.sync += [state.eq(fsm.encoding["HUNT"]),
                         self.garbage_bytes.eq(self.garbage_bytes)]
        return m
