"""Code for targets outside the simulation: the plant as an FMU (:mod:`.fmu`)."""

__all__: list[str] = []
