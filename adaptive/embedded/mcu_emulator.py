"""A Cortex-M4F emulator (unicorn) that runs functions of a bare-metal ELF and counts their cost.

The ELF is linked by :mod:`adaptive.embedded.mcu_build`: code and constants in flash at
0x08000000, data in SRAM at 0x20000000, the stack between the linker symbols ``_stack_bottom``
and ``_stack_top``. The emulator is the loader: it copies each loadable segment to its run
address, sets SP and calls a function by setting PC to its Thumb address and LR to a return
address where it stops. unicorn 2.1's Cortex-M4 model executes FPv4-SP instructions without
the CPACR write that a real chip's startup code makes.

A block hook decodes each basic block once (Capstone), costs it by
:mod:`adaptive.embedded.mcu_cycles` and records its index; after the call the trace of block
indices gives the counts (a block ends in a taken transfer when the next one does not start
where it ends). A read hook on flash counts data reads from flash. The stack is painted
before the first call and its deepest use read back by :meth:`Cortexm4Emulator.stack_peak`.
"""

from __future__ import annotations

import bisect
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from .mcu_cycles import FLASH_WAIT_STATES, TAKEN_REFILL, block_cost

__all__ = ["FLASH_BASE", "FLASH_SIZE", "RAM_BASE", "RAM_SIZE", "CallCost", "Cortexm4Emulator"]

#: STM32F405 memory map: 1 MB flash, 128 KB SRAM1+2 (the 64 KB CCM is left out: no DMA, and
#: the linker places nothing there).
FLASH_BASE, FLASH_SIZE = 0x0800_0000, 1 << 20
RAM_BASE, RAM_SIZE = 0x2000_0000, 128 << 10
#: Return address of a call (Thumb bit set); an address in flash that the linker never fills.
_RETURN = FLASH_BASE + FLASH_SIZE - 0x100
_STACK_PAINT = b"\xa5"


@dataclass
class CallCost:
    """What one call of a function executed."""

    instructions: int = 0
    """Instructions executed (an IT block's skipped instructions included: they take a slot)."""
    core_cycles: int = 0
    """Cycles at zero wait states (:mod:`adaptive.embedded.mcu_cycles`)."""
    flash_cycles: float = 0.0
    """Cycles without ART cache hits: fetch-bound blocks, 5 wait states per taken transfer
    and per data read from flash."""
    flash_reads: int = 0
    """Data reads from flash."""
    classes: dict[str, int] = field(default_factory=dict)
    """Instructions of each class."""
    functions: dict[str, int] = field(default_factory=dict)
    """Instructions executed in each function (by the ELF's symbol table)."""
    unclassified: set[str] = field(default_factory=set)
    """Names of executed instructions of no known class."""


class Cortexm4Emulator:
    """A bare-metal Cortex-M4F ELF loaded into unicorn, its functions callable by name.

    Parameters
    ----------
    elf : Path
        The linked ELF (see :mod:`adaptive.embedded.mcu_build`).
    max_instructions : int
        Limit of one call; a call that reaches it raises ``RuntimeError`` (a runaway loop).

    Raises
    ------
    ValueError
        If the ELF has no ``_stack_bottom``/``_stack_top`` symbols or a segment lies outside
        the flash and RAM of the memory map.
    """

    def __init__(self, elf: Path, max_instructions: int = 10_000_000) -> None:
        import capstone
        import unicorn
        from elftools.elf.elffile import ELFFile

        self.elf = Path(elf)
        self.max_instructions = max_instructions
        with open(self.elf, "rb") as stream:
            image = ELFFile(stream)
            self.symbols = _symbols(image)
            segments = [(s["p_vaddr"], s.data()) for s in image.iter_segments()
                        if s["p_type"] == "PT_LOAD" and s["p_filesz"]]
        for name in ("_stack_bottom", "_stack_top"):
            if name not in self.symbols:
                raise ValueError(f"{self.elf}: no symbol {name!r}; link with mcu_build's script")
        # One name per address: a public alias before compiler_rt's, then the shortest.
        functions: dict[int, str] = {}
        for name, (a, kind) in sorted(self.symbols.items(), key=lambda s: (
                s[0].startswith("compiler_rt."), len(s[0]), s[0])):
            if kind == "func":
                functions.setdefault(a & ~1, name)
        self._function_starts = sorted(functions)
        self._function_names = [functions[a] for a in self._function_starts]

        self._uc = unicorn.Uc(unicorn.UC_ARCH_ARM, unicorn.UC_MODE_THUMB | unicorn.UC_MODE_MCLASS)
        self._uc.ctl_set_cpu_model(unicorn.arm_const.UC_CPU_ARM_CORTEX_M4)
        self._uc.mem_map(FLASH_BASE, FLASH_SIZE)
        self._uc.mem_map(RAM_BASE, RAM_SIZE)
        for address, data in segments:
            if not (_inside(address, len(data), FLASH_BASE, FLASH_SIZE)
                    or _inside(address, len(data), RAM_BASE, RAM_SIZE)):
                raise ValueError(f"{self.elf}: segment at {address:#x} ({len(data)} bytes) "
                                 "outside flash 0x08000000+1M and RAM 0x20000000+128K")
            self._uc.mem_write(address, data)
        self._stack = (self.symbols["_stack_bottom"][0], self.symbols["_stack_top"][0])
        self._uc.mem_write(self._stack[0], _STACK_PAINT * (self._stack[1] - self._stack[0]))

        self._disasm = capstone.Cs(capstone.CS_ARCH_ARM,
                                   capstone.CS_MODE_THUMB | capstone.CS_MODE_MCLASS)
        self._disasm.detail = True
        self._blocks = _BlockTable()
        self._trace: list[int] = []
        self._flash_reads = 0
        self._uc.hook_add(unicorn.UC_HOOK_BLOCK, self._on_block)
        self._uc.hook_add(unicorn.UC_HOOK_MEM_READ, self._on_flash_read,
                          begin=FLASH_BASE, end=FLASH_BASE + FLASH_SIZE - 1)
        self._regs = unicorn.arm_const

    def address(self, name: str) -> int:
        """Address of a symbol (a function's without its Thumb bit).

        Parameters
        ----------
        name : str
            Symbol name.

        Returns
        -------
        int

        Raises
        ------
        KeyError
            If the ELF has no such symbol.
        """
        if name not in self.symbols:
            raise KeyError(f"{self.elf}: no symbol {name!r}")
        address, kind = self.symbols[name]
        return address & ~1 if kind == "func" else address

    def write(self, name: str, data: bytes) -> None:
        """Write bytes at a data symbol's address."""
        self._uc.mem_write(self.address(name), data)

    def read(self, name: str, n_bytes: int) -> bytes:
        """Read bytes at a data symbol's address."""
        return bytes(self._uc.mem_read(self.address(name), n_bytes))

    def call(self, name: str, args: tuple[int, ...] = ()) -> tuple[int, CallCost]:
        """Call a function with up to four integer arguments.

        Parameters
        ----------
        name : str
            The function's symbol.
        args : tuple of int
            Arguments in r0-r3 (AAPCS).

        Returns
        -------
        r0 : int
            The return register.
        cost : CallCost
            What the call executed, from its first instruction to its return.

        Raises
        ------
        RuntimeError
            If the call faults or runs past ``max_instructions``.
        """
        import unicorn

        if len(args) > 4:
            raise ValueError(f"{name}: {len(args)} arguments, at most 4 (r0-r3)")
        regs = self._regs
        for reg, value in zip((regs.UC_ARM_REG_R0, regs.UC_ARM_REG_R1, regs.UC_ARM_REG_R2,
                               regs.UC_ARM_REG_R3), args, strict=False):
            self._uc.reg_write(reg, value & 0xFFFF_FFFF)
        self._uc.reg_write(regs.UC_ARM_REG_SP, self._stack[1])
        self._uc.reg_write(regs.UC_ARM_REG_LR, _RETURN | 1)
        self._trace, self._flash_reads = [], 0
        try:
            self._uc.emu_start(self.address(name) | 1, _RETURN, count=self.max_instructions)
        except unicorn.UcError as error:
            pc = self._uc.reg_read(regs.UC_ARM_REG_PC)
            raise RuntimeError(f"{self.elf}: {name} faulted at {pc:#x}: {error}") from error
        if self._uc.reg_read(regs.UC_ARM_REG_PC) != _RETURN:
            raise RuntimeError(f"{self.elf}: {name} ran {self.max_instructions} instructions "
                               "without returning")
        return self._uc.reg_read(regs.UC_ARM_REG_R0), self._blocks.cost(self._trace,
                                                                          self._flash_reads)

    def stack_peak(self) -> int:
        """Deepest stack use of all calls so far [bytes] (the painted bytes overwritten).

        Raises
        ------
        RuntimeError
            If the stack's lowest byte was overwritten (an overflow of the reserved stack).
        """
        bottom, top = self._stack
        used = bytes(self._uc.mem_read(bottom, top - bottom))
        untouched = len(used) - len(used.lstrip(_STACK_PAINT))
        if untouched == 0:
            raise RuntimeError(f"{self.elf}: the stack overflowed its {top - bottom} bytes")
        return top - bottom - untouched

    def _on_block(self, uc: Any, address: int, size: int, _: Any) -> None:
        index = self._blocks.index.get((address, size))
        if index is None:
            index = self._decode(address, size)
        self._trace.append(index)

    def _on_flash_read(self, uc: Any, access: int, address: int, size: int, value: int,
                       _: Any) -> None:
        self._flash_reads += 1

    def _decode(self, address: int, size: int) -> int:
        code = bytes(self._uc.mem_read(address, size))
        decoded = [(i.insn_name(), len(i.operands), i.size)
                   for i in self._disasm.disasm(code, address)]
        if sum(s for *_, s in decoded) != size:
            raise RuntimeError(f"{self.elf}: Capstone could not decode the block at "
                               f"{address:#x} ({size} bytes)")
        k = bisect.bisect_right(self._function_starts, address) - 1
        return self._blocks.add(address, size, decoded,
                                self._function_names[k] if k >= 0 else "?")


class _BlockTable:
    """The decoded blocks as columns, for costing a trace of block indices with numpy."""

    def __init__(self) -> None:
        self.index: dict[tuple[int, int], int] = {}
        self._rows: list[tuple[int, int, int, int, float, float, int]] = []
        self._classes: list[dict[str, int]] = []
        self._unclassified: list[tuple[str, ...]] = []
        self._functions: list[str] = []
        self._columns: tuple[np.ndarray, ...] | None = None

    def add(self, address: int, size: int, decoded: list[tuple[str, int, int]],
            function: str) -> int:
        cost = block_cost(decoded)
        self.index[(address, size)] = len(self._rows)
        self._rows.append((address, address + size, cost.n_instructions, cost.core_cycles,
                           cost.flash_cycles(False), cost.flash_cycles(True),
                           _intern(self._functions, function)))
        self._classes.append(cost.classes)
        self._unclassified.append(cost.unclassified)
        self._columns = None
        return len(self._rows) - 1

    def cost(self, trace: list[int], flash_reads: int) -> CallCost:
        if not trace:
            return CallCost()
        if self._columns is None:
            self._columns = tuple(np.array(c) for c in zip(*self._rows, strict=True))
        start, end, n_instructions, core, flash_fall, flash_taken, function = self._columns
        ids = np.array(trace)
        taken = np.ones(len(ids), dtype=bool)  # the last block returns
        taken[:-1] = start[ids[1:]] != end[ids[:-1]]
        runs = np.bincount(ids, minlength=len(self._rows))
        executed = np.flatnonzero(runs)
        classes: dict[str, int] = {}
        for i in executed:
            for cls, n in self._classes[i].items():
                classes[cls] = classes.get(cls, 0) + int(runs[i] * n)
        per_function = np.bincount(function[executed], weights=runs[executed]
                                   * n_instructions[executed], minlength=len(self._functions))
        return CallCost(
            instructions=int(runs @ n_instructions),
            core_cycles=int(runs @ core) + TAKEN_REFILL * int(taken.sum()),
            flash_cycles=float(np.where(taken, flash_taken[ids], flash_fall[ids]).sum()
                               + FLASH_WAIT_STATES * flash_reads),
            flash_reads=flash_reads, classes=classes,
            functions={self._functions[f]: int(n) for f, n in enumerate(per_function) if n},
            unclassified={name for i in executed for name in self._unclassified[i]})


def _intern(names: list[str], name: str) -> int:
    if name not in names:
        names.append(name)
    return names.index(name)


def _inside(address: int, size: int, base: int, length: int) -> bool:
    return base <= address and address + size <= base + length


def _symbols(image: Any) -> dict[str, tuple[int, str]]:
    """Named symbols of an ELF: name -> (value, "func" or "object"/"notype")."""
    table = image.get_section_by_name(".symtab")
    if table is None:
        raise ValueError("the ELF has no symbol table (do not strip it)")
    kinds = {"STT_FUNC": "func", "STT_OBJECT": "object", "STT_NOTYPE": "notype"}
    return {s.name: (s["st_value"], kinds[s["st_info"]["type"]]) for s in table.iter_symbols()
            if s.name and s["st_info"]["type"] in kinds and not s.name.startswith("$")}
