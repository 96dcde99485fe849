"""The executor ``run_node`` builds for each role: the loop's nodes inline (unless
``transport.delivery = "queue"``), the recorder batched with its bounded queue, the link queued."""

from __future__ import annotations

import pytest

from harness.nodes.recorder import RECORDER_MAX_PENDING, RECORDER_WAKE_PERIOD_NS
from harness.nodes.registry import node_class
from harness.nodes.runner import node_executor
from harness.scenario import Scenario
from harness.transport.executor import RealtimeExecutor
from harness.wire.enums import Role

LOOP = {Role.PLANT, Role.CONTROLLER, Role.BRIDGE}


@pytest.mark.parametrize("delivery", ["inline", "queue"])
@pytest.mark.parametrize("role", [Role.PLANT, Role.CONTROLLER, Role.BRIDGE, Role.LINK, Role.RECORDER])
def test_each_role_gets_the_executor_its_class_asks_for(role: Role, delivery: str) -> None:
    ex = node_executor(node_class(role), Scenario(transport={"delivery": delivery}))
    try:
        assert ex.inline == (role in LOOP and delivery == "inline")
        if role is Role.RECORDER:
            assert ex.wake_period_s == pytest.approx(RECORDER_WAKE_PERIOD_NS / 1e9)
            assert ex.MAX_PENDING == RECORDER_MAX_PENDING
        else:
            assert ex.wake_period_s is None
            assert ex.MAX_PENDING == RealtimeExecutor.MAX_PENDING
    finally:
        ex.close()
