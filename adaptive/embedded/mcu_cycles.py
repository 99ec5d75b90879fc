"""Cortex-M4F cycle model: instruction classes, their cycle counts and the flash fetch bound.

Cycle counts per class, from ARM's Cortex-M4 Technical Reference Manual (r0p1, Table 3-1
"Cortex-M4 instruction set summary" and Table 7-1 "FPU instruction set"), with the worst case
where the manual gives a range:

=================  =======  ==========================================================
class              cycles   instructions
=================  =======  ==========================================================
alu                1        data processing, moves, compares, shifts, extends, IT, NOP
mul                1        MUL, SMULL/UMULL, SMLAL/UMLAL, SMUL*/SMLA* (MLA/MLS: 2)
div                12       SDIV/UDIV (2-12, data dependent: the worst case)
load_store         2        LDR/STR of a byte, halfword or word (LDRD/STRD: 3)
load_store_multi   1 + N    LDM/STM/PUSH/POP of N registers
branch             1 (+P)   B, BL, BX, BLX, CBZ/CBNZ (TBB/TBH: 2); +P = 2 when taken
fp_alu             1        VADD/VSUB/VMUL/VNMUL/VABS/VNEG/VCMP/VCVT/VMOV/VMRS/VMSR.F32
                            (VMOV of two core registers: 2)
fp_mac             3        VMLA/VMLS/VNMLA/VNMLS, VFMA/VFMS/VFNMA/VFNMS.F32
fp_div_sqrt        14       VDIV.F32, VSQRT.F32
fp_load_store      2        VLDR/VSTR
fp_load_store_m    1 + N    VLDM/VSTM/VPUSH/VPOP of N registers
=================  =======  ==========================================================

A control transfer is *taken* when the next executed instruction is not the one after it in
memory; it then costs the pipeline refill P = 2 (the manual's 1-3, by target alignment and
width). Loads are counted without the manual's pipelining of neighbouring loads (N + 1 for N
back-to-back loads), so the core count is an upper estimate for load-heavy code.

Flash: at 168 MHz the STM32F405 runs its flash with 5 wait states (RM0090, Table 10); one fetch
brings a 128-bit line. The ART accelerator (64-line instruction cache, 8-line data cache and a
prefetch buffer) hides them when code and constants hit its caches. Two estimates bracket the
real figure:

- ``core``: zero wait states (every fetch hits the ART caches): the sum of the class cycles.
- ``flash``: no cache hits, prefetch only. A sequential line arrives every 6 cycles, so a
  basic block of ``b`` code bytes takes at least ``6 b / 16`` cycles; each taken transfer
  waits 5 cycles for its first line, and each data read from flash (constant pools, const
  tables) waits 5 cycles. Per block: ``max(core, 6 b / 16)`` plus those waits.

The step's code of a controller is straight-line generated code larger than the ART's 1 KB
instruction cache, so ``flash`` is the figure to hold against a deadline.
"""

from __future__ import annotations

from dataclasses import dataclass

__all__ = ["CLASS_CYCLES", "FLASH_LINE_BYTES", "FLASH_WAIT_STATES", "TAKEN_REFILL",
           "BlockCost", "block_cost", "instruction_class"]

#: Cycles of one instruction of each class (multi-register classes: per register, plus 1).
CLASS_CYCLES: dict[str, int] = {
    "alu": 1, "mul": 1, "div": 12, "load_store": 2, "load_store_multi": 1, "branch": 1,
    "fp_alu": 1, "fp_mac": 3, "fp_div_sqrt": 14, "fp_load_store": 2, "fp_load_store_m": 1,
    "unclassified": 1,
}
#: Pipeline refill of a taken control transfer [cycles] (TRM: 1-3).
TAKEN_REFILL = 2
#: Flash wait states of the STM32F405 at 168 MHz and 2.7-3.6 V (RM0090, Table 10).
FLASH_WAIT_STATES = 5
#: Bytes of one flash line fetch (128 bits).
FLASH_LINE_BYTES = 16

_ALU = frozenset(
    "add adc adds adcs addw sub subw sbc rsb rsbs subs sbcs mov movs movw movt mvn mvns cmp cmn "
    "tst teq and ands orr orrs eor eors bic bics orn orns lsl lsls lsr lsrs asr asrs ror rors rrx "
    "uxtb uxth sxtb sxth uxtab uxtah sxtab sxtah ubfx sbfx bfi bfc clz rbit rev rev16 revsh adr "
    "nop it ssat usat qadd qsub qdadd qdsub sel uadd8 usub8 sadd8 ssub8 usad8 usada8 pkhbt "
    "pkhtb".split())
_MUL = frozenset("mul muls smull umull smlal umlal smulbb smulbt smultb smultt smulwb smulwt "
                 "smlabb smlabt smlatb smlatt smlawb smlawt smmul smmla smuad smusd".split())
_MUL2 = frozenset(["mla", "mls"])
_DIV = frozenset(["sdiv", "udiv"])
_LS = frozenset("ldr ldrb ldrh ldrsb ldrsh str strb strh ldrex strex ldrt strt".split())
_LS_DOUBLE = frozenset(["ldrd", "strd"])
_LS_MULTI = frozenset("ldm ldmia ldmdb stm stmia stmdb push pop".split())
_BRANCH = frozenset("b bl bx blx cbz cbnz".split())
_TABLE_BRANCH = frozenset(["tbb", "tbh"])
_FP_ALU = frozenset("vadd vsub vmul vnmul vabs vneg vcmp vcmpe vcvt vcvtr vmov vmrs vmsr "
                    "fconsts fmstat"
                    .split())
_FP_MAC = frozenset("vmla vmls vnmla vnmls vfma vfms vfnma vfnms".split())
_FP_DIV_SQRT = frozenset(["vdiv", "vsqrt"])
_FP_LS = frozenset(["vldr", "vstr"])
_FP_LS_MULTI = frozenset("vldm vldmia vldmdb vstm vstmia vstmdb vpush vpop".split())
_NO_BASE_REGISTER = frozenset(["push", "pop", "vpush", "vpop"])


def instruction_class(name: str, n_operands: int) -> tuple[str, int]:
    """Class and cycles (not-taken, zero wait states) of one Thumb-2/FPv4 instruction.

    Parameters
    ----------
    name : str
        Capstone's instruction name (``insn_name()``: no condition code, no ``.w``/``.f32``).
    n_operands : int
        Operands that Capstone decoded (register lists count one per register).

    Returns
    -------
    cls : str
        A key of :data:`CLASS_CYCLES`; ``"unclassified"`` (1 cycle) for any other instruction.
    cycles : int
        Its cycles by the table of the module docstring.
    """
    if name in _ALU:
        return "alu", 1
    if name in _MUL or name in _MUL2:
        return "mul", 2 if name in _MUL2 else 1
    if name in _DIV:
        return "div", CLASS_CYCLES["div"]
    if name in _LS or name in _LS_DOUBLE:
        return "load_store", 3 if name in _LS_DOUBLE else 2
    if name in _LS_MULTI or name in _FP_LS_MULTI:
        registers = n_operands - (0 if name in _NO_BASE_REGISTER else 1)
        return ("load_store_multi" if name in _LS_MULTI else "fp_load_store_m"), 1 + registers
    if name in _BRANCH or name in _TABLE_BRANCH:
        return "branch", 2 if name in _TABLE_BRANCH else 1
    if name in _FP_ALU:
        return "fp_alu", 2 if name == "vmov" and n_operands > 2 else 1
    if name in _FP_MAC:
        return "fp_mac", CLASS_CYCLES["fp_mac"]
    if name in _FP_DIV_SQRT:
        return "fp_div_sqrt", CLASS_CYCLES["fp_div_sqrt"]
    if name in _FP_LS:
        return "fp_load_store", CLASS_CYCLES["fp_load_store"]
    return "unclassified", CLASS_CYCLES["unclassified"]


@dataclass(frozen=True)
class BlockCost:
    """Static cost of one basic block (its transfers and flash reads are added as they run)."""

    n_instructions: int
    """Instructions in the block."""
    n_bytes: int
    """Code bytes of the block."""
    core_cycles: int
    """Sum of the class cycles, zero wait states, final transfer not taken."""
    classes: dict[str, int]
    """Instructions of each class."""
    unclassified: tuple[str, ...]
    """Names of the instructions of no known class (charged 1 cycle each)."""

    def flash_cycles(self, taken: bool) -> float:
        """Cycles without ART cache hits (prefetch only), before the block's flash data reads.

        Parameters
        ----------
        taken : bool
            Whether the block ends in a taken control transfer.

        Returns
        -------
        float
            ``max(core, 6 b / 16)`` with the refill of a taken transfer and, on entering the
            next block, its first line's wait states.
        """
        core = self.core_cycles + (TAKEN_REFILL if taken else 0)
        fetch = (FLASH_WAIT_STATES + 1) * self.n_bytes / FLASH_LINE_BYTES
        return max(core, fetch) + (FLASH_WAIT_STATES if taken else 0)


def block_cost(instructions: list[tuple[str, int, int]]) -> BlockCost:
    """Cost of a basic block from its decoded instructions.

    Parameters
    ----------
    instructions : list of (str, int, int)
        Per instruction: Capstone's name, operand count and size [bytes].

    Returns
    -------
    BlockCost
    """
    classes: dict[str, int] = {}
    cycles = 0
    unknown = []
    for name, n_operands, _ in instructions:
        cls, c = instruction_class(name, n_operands)
        classes[cls] = classes.get(cls, 0) + 1
        cycles += c
        if cls == "unclassified":
            unknown.append(name)
    return BlockCost(len(instructions), sum(size for *_, size in instructions), cycles,
                     classes, tuple(unknown))
