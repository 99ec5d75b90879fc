"""The small campaign of short runs shared by the campaign tests."""

from __future__ import annotations

#: A small campaign of short runs: a gain grid, plant and disturbance draws, seeds, and a
#: choice whose last value breaks the azimuth inertia's triangle inequality (error rows).
SMALL = """\
description = "test campaign"
scenario = "example1"
controllers = ["adrc"]
runs = 8
seed = 11
tolerance_deg = [0.2, 0.2]
duration_s = 0.5

[vary.omega_o]
target = ["controller.adrc.azimuth.omega_o", "controller.adrc.elevation.omega_o"]
how = "value"
grid = [50.0, 80.0]

[vary.m_m]
target = "params.m_m"
how = "factor"
distribution = "normal"
mean = 1.0
std = 0.05
low = 0.9
high = 1.1

[vary.Gm_z_mm]
target = "params.r_Gm.z"
how = "offset"
distribution = "uniform"
low = -2.0
high = 2.0

[vary.eq7_az]
target = "scale.azimuth"
how = "factor"
distribution = "loguniform"
low = 0.5
high = 2.0

[vary.flight_seed]
target = "base_motion.seed"
how = "value"
distribution = "integers"
low = 0
high = 1000

[vary.Ja_zz]
target = "params.J_a.zz"
how = "factor"
distribution = "choice"
values = [1.0, 1.01, 0.9]
"""


def write_campaign(tmp_path, text: str = SMALL, name: str = "small"):
    path = tmp_path / f"{name}.toml"
    path.write_text(text)
    return path
