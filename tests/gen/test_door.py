"""A lazy door (:func:`gen.door.attach`): names imported on first use, errors named."""

import subprocess
import sys

import pytest

from gen import door


def test_a_name_is_imported_on_first_use_and_only_its_module():
    # a fresh interpreter: hdl.io's door, asked for the frame format, loads no gateware block
    code = ("import sys, hdl.io\n"
            "assert not [m for m in sys.modules if m.startswith('hdl.io.')]\n"
            "from hdl.io import Command, link_format\n"
            "assert Command is link_format.Command\n"
            "print(sorted(m for m in sys.modules if m.startswith('hdl.io.')))\n")
    out = subprocess.run([sys.executable, "-W", "error", "-c", code], capture_output=True,
                         text=True, check=True).stdout
    assert out.strip() == "['hdl.io.link_format']"


def test_an_unknown_name_is_an_attribute_error():
    import hdl.io
    with pytest.raises(AttributeError, match="module 'hdl.io' has no attribute 'Nope'"):
        hdl.io.Nope  # noqa: B018
    with pytest.raises(ImportError, match="Nope"):
        from hdl.io import Nope  # noqa: F401


@pytest.mark.parametrize("attrs, submodules", [
    ({"a": ["x"], "b": ["x"]}, ()),          # the same name twice
    ({"a": ["wire"]}, ("wire",)),            # a name shadowed by a public module
    ({"a": ["b"], "b": ["y"]}, ()),          # a name shadowed by a module it names
])
def test_a_name_given_twice_or_shadowed_is_refused(attrs, submodules):
    with pytest.raises(ValueError, match="given twice or shadowed"):
        door.attach("pkg", submodules=submodules, attrs=attrs)
