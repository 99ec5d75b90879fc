"""Embedded targets of the controllers: C export, MCU measurement, plant FMU."""

__all__: list[str] = []
