"""Fixtures of the campaign tests: the small campaign and its serial run, once per session
(the serial and the distributed tests compare against the same table)."""

from __future__ import annotations

import pytest
from campaign_fixtures import write_campaign

from scenarios.campaign import load_campaign
from scenarios.campaign_exec import run_campaign


@pytest.fixture(scope="session")
def small(tmp_path_factory):
    return load_campaign(write_campaign(tmp_path_factory.mktemp("campaign")))


@pytest.fixture(scope="session")
def serial(small, tmp_path_factory):
    """The small campaign run serially, in-process: (out folder, outcome)."""
    out = tmp_path_factory.mktemp("serial")
    return out, run_campaign(small, out, workers=0, batch_size=3)


