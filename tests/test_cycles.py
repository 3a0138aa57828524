"""The Cortex-M3 cycle estimate: instruction classes, a hand-counted trace, and QEMU's known answers."""

import pytest

from codegen.spec import load_spec
from hil.targets.cycles import call_costs, classify, parse_trace, trace_profile_image
from hil.targets.profile import profile

pytestmark = pytest.mark.xdist_group("cycles")  # its module fixtures are built once, on one worker

CONFIG = "configs/default.toml"


@pytest.mark.parametrize(
    "mnemonic, cls",
    [
        ("bls", "branch"),
        ("ble.n", "branch"),
        ("bl", "branch"),
        ("bx", "branch"),
        ("cbnz", "branch"),
        ("adds", "alu"),
        ("lsls", "alu"),
        ("teq.w", "alu"),
        ("movne", "alu"),
        ("subseq", "alu"),
        ("itte", "it"),
        ("smlal", "mlal"),
        ("umull", "mull"),
        ("mla", "mla"),
        ("muls", "mul"),
        ("udiv", "div"),
        ("ldrbeq.w", "load"),
        ("ldrd", "pair"),
        ("strh.w", "store"),
        ("pop", "multiple"),
        ("stmdb", "multiple"),
        ("tbb", "table_branch"),
    ],
)
def test_mnemonics_get_their_cortex_m3_class(mnemonic, cls):
    assert classify(mnemonic) == cls


def test_an_untimed_instruction_is_refused():
    with pytest.raises(ValueError, match=r"vmul\.f32"):
        classify("vmul.f32")


LOG = """\
----------------
IN: f
0x00000100:  2001       movs     r0, #1
0x00000102:  e8bd 00f0  pop.w    {r4, r5, r6, r7}
0x00000106:  fba0 2301  umull    r2, r3, r0, r1
0x0000010a:  d0f9       beq      #0x100
Trace 0: 0x7f00 [00000000/00000100/00000110/ff000200] f
Trace 0: 0x7f00 [00000000/00000100/00000110/ff000200] f
----------------
IN: g
0x0000010c:  4770       bx       lr
Trace 0: 0x7f40 [00000000/0000010c/00000110/ff000200] g
----------------
IN: main
0x00000200:  bf00       nop
Trace 0: 0x7f80 [00000000/00000200/00000110/ff000200] main
"""


def test_a_hand_counted_trace():
    # f runs twice (its branch taken back to 0x100, then falling through to g), g returns to main
    blocks, runs = parse_trace(LOG.splitlines())
    assert [pc for pc, _ in runs] == [0x100, 0x100, 0x10C, 0x200]
    (call,) = call_costs(blocks, runs, "f", "main")
    # movs 1, pop 1 + 4, umull 3..5, beq 1 (+ 1..3 when taken); bx 1 + 1..3
    assert call.instructions == 9
    assert (call.best, call.worst) == ((1 + 5 + 3 + 2) + (1 + 5 + 3 + 1) + 2, (1 + 5 + 5 + 4) + (1 + 5 + 5 + 1) + 4)
    assert call.by_class["mull"] == 2
    (without_g,) = call_costs(blocks, runs, "f", "main", exclude=("g",))
    assert without_g.instructions == 8


@pytest.fixture(scope="module")
def traced():
    spec = load_spec(CONFIG)
    return spec, trace_profile_image(spec, "qemu-mps2-an385", "fixed", steps=4)


def test_the_known_answer_under_qemu(traced):
    _, (blocks, runs) = traced
    calls = call_costs(blocks, runs, "nop1000", "main")
    assert len(calls) == 4
    for c in calls:  # 1000 NOP and BX LR (its BL is the caller's)
        assert (c.instructions, c.best, c.worst) == (1001, 1002, 1004)


def test_the_trace_counts_the_instructions_icount_counts(traced):
    spec, (blocks, runs) = traced
    p = spec.codegen.prefix
    calls = call_costs(blocks, runs, f"{p}_core_step", "main", exclude=(f"{p}_profile_mark", f"{p}_board_ticks"))
    assert len(calls) == 4
    icount = profile(spec, "qemu-mps2-an385", "fixed", steps=4)["instructions"]
    # the steps differ (the first aligns; a scalar update's cost depends on what it proves), so the means
    assert sum(c.instructions for c in calls) / len(calls) == pytest.approx(icount["core_step"], rel=0.01)
    for c in calls:
        assert c.instructions < c.best < c.worst < 3 * c.instructions  # SMLAL (7) and UDIV (12) are a small share
