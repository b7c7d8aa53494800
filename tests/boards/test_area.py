"""The board area report's tables (``boards.area``): which block a register group belongs to,
and the memories Yosys left in logic, by module (from canned Yosys output)."""

import json

from boards.area import BOARD_BLOCKS, BOARD_REST, memories_in_logic
from boards.area_core import blocks_of


def test_board_blocks_sort_groups_by_submodule():
    groups = {name: {"registers": 1, "luts": 2.0} for name in (
        "core.engine.s", "mem core", "core.z3_<i>", "parser.frames_ok", "dispatch.status",
        "framer.crc", "uart_tx", "uart_rx", "pwm.offset_<i>", "pwm_a", "logger.wr__addr",
        "mem logger", "log_z3", "adc.frame.rx", "adc_cs", "watchdog.faults",
        "z3_over_limit_<i>", "pwm_code_<i>", "phase", "port leds")}
    blocks = blocks_of(groups, BOARD_BLOCKS, BOARD_REST)
    by_group = {g: name for name, b in blocks.items() for g in b["groups"]}
    names = dict(BOARD_BLOCKS)
    assert list(names)[0].startswith("core: datapath")
    expected = {
        "core.engine.s": 0, "mem core": 0, "core.z3_<i>": 1, "parser.frames_ok": 3,
        "dispatch.status": 4, "framer.crc": 5, "uart_tx": 6, "uart_rx": 6,
        "pwm.offset_<i>": 7, "pwm_a": 7, "pwm_code_<i>": 7, "logger.wr__addr": 8,
        "mem logger": 8, "log_z3": 8, "adc.frame.rx": 9, "adc_cs": 9, "watchdog.faults": 10,
        "z3_over_limit_<i>": 10}
    assert {g: by_group[g] for g in expected} == {
        g: BOARD_BLOCKS[k][0] for g, k in expected.items()}
    assert by_group["phase"] == by_group["port leds"] == BOARD_REST
    assert sum(b["luts"] for b in blocks.values()) == 2.0 * len(groups)


def test_memories_in_logic_by_module(tmp_path):
    def mem(width, size):
        return {"type": "$mem_v2", "parameters": {"WIDTH": format(width, "032b"),
                                                 "SIZE": size}}
    cells = {
        "$flatten\\core.\\engine.$auto$proc_rom.cc:155:do_switch$1": mem(1, 32),
        "$flatten\\core.\\engine.$auto$proc_rom.cc:155:do_switch$2": mem(29, 16),
        "$flatten\\dispatch.$memory\\table": mem(8, 4),
        "$flatten\\core.\\engine.$and$3": {"type": "$and", "parameters": {}},
    }
    path = tmp_path / "mem_in_logic.json"
    path.write_text(json.dumps({"modules": {"adrc_board": {"cells": cells}}}))
    assert memories_in_logic(path) == {
        "core.engine": {"count": 2, "bits": 32 + 29 * 16, "tables": 2},
        "dispatch": {"count": 1, "bits": 32, "tables": 0},
    }
