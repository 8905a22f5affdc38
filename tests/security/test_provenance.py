"""Goals with provenance (fleet.security.provenance): signed by their setter, checked against the
fleet CA, one answer per robot. Real certificates from the fleet's own CA code."""

from __future__ import annotations

import base64
import datetime as dt
from pathlib import Path

import pytest
from securekit import make_certs, tls_of

from fleet.schemas import keys
from fleet.schemas.config import FleetConfig
from fleet.schemas.messages import Goal, decode, encode
from fleet.security.authority import init_ca, issue
from fleet.security.provenance import OPEN, one_per_robot, robots_set_goals, seal_for


def _config(tmp_path: Path, *, failover: bool, mode: str = "centralized") -> FleetConfig:
    return FleetConfig.model_validate(
        {
            "fleet": "f",
            "scenario": "case3",
            "mode": mode,
            "failover": {"enabled": failover},
            "security": {},
            "robots": [{"id": k, "link": f"tcp:127.0.0.1:{9000 + k}"} for k in (1, 2, 3)],
        }
    )


@pytest.fixture(scope="module")
def certs(tmp_path_factory: pytest.TempPathFactory) -> Path:
    return make_certs(tmp_path_factory.mktemp("certs"))


def _goal(rid: int, x_m: float, y_m: float = 1.0, **kw: object) -> Goal:
    return Goal(robot_id=rid, x_m=x_m, y_m=y_m, tolerance_m=0.1, **kw)


def test_a_masters_goal_verifies_and_a_tampered_one_does_not(certs, tmp_path):
    cfg = _config(tmp_path, failover=False)
    master = seal_for(cfg, "f", tls_of(certs, "master"), signs=True)
    agent = seal_for(cfg, "f", tls_of(certs, "robot-2"), signs=False)
    signed = master.sign(_goal(1, 4.0))
    assert signed.signer_b64
    assert signed.signature_b64
    # Over the wire and back, it still verifies.
    assert agent.check(decode(encode(signed), Goal)) is None
    assert agent.setter(signed).role == "master"
    for field, value in (("x_m", 42.0), ("robot_id", 2), ("reached", True), ("y_m", -7.0)):
        assert agent.check(signed.model_copy(update={field: value})) is not None, field
    assert agent.check(_goal(1, 4.0)) == "unsigned goal"
    # Another fleet's goal is no goal of this one (the fleet name is signed).
    other = seal_for(cfg, "g", tls_of(certs, "robot-2"), signs=False)
    assert other.check(signed) is not None


def test_a_robot_may_sign_only_its_own_goal_and_only_when_robots_set_goals(certs, tmp_path):
    central = _config(tmp_path, failover=False)
    failover = _config(tmp_path, failover=True)
    assert not robots_set_goals(central)
    assert robots_set_goals(failover)
    liar = seal_for(failover, "f", tls_of(certs, "robot-2"), signs=True)
    checker = seal_for(failover, "f", tls_of(certs, "robot-1"), signs=False)
    assert checker.check(liar.sign(_goal(2, 3.0))) is None
    assert "may not set robot 1's goal" in (checker.check(liar.sign(_goal(1, 42.0))) or "")
    strict = seal_for(central, "f", tls_of(certs, "robot-1"), signs=False)
    assert "may not set robot 2's goal" in (strict.check(liar.sign(_goal(2, 3.0))) or "")
    # An operator's certificate sets no goal at all.
    op = seal_for(failover, "f", tls_of(certs, "operator"), signs=True)
    assert "may not set" in (checker.check(op.sign(_goal(1, 1.0))) or "")


def test_a_certificate_of_another_ca_or_out_of_date_is_refused(certs, tmp_path):
    cfg = _config(tmp_path, failover=False)
    rogue = tmp_path / "rogue"
    init_ca(rogue, fleet="rogue")
    issue(rogue, "master", "master")
    forged = seal_for(cfg, "f", tls_of(rogue, "master"), signs=True).sign(_goal(1, 42.0))
    checker = seal_for(cfg, "f", tls_of(certs, "robot-1"), signs=False)
    assert checker.check(forged) == "signer not issued by the fleet CA"
    signed = seal_for(cfg, "f", tls_of(certs, "master"), signs=True).sign(_goal(1, 4.0))
    later = seal_for(cfg, "f", tls_of(certs, "robot-1"), signs=False)
    later._now = lambda: dt.datetime.now(dt.UTC) + dt.timedelta(days=10_000)  # type: ignore[attr-defined]
    assert "not valid now" in (later.check(signed) or "")
    garbage = signed.model_copy(update={"signer_b64": base64.b64encode(b"nope").decode()})
    assert checker.check(garbage) == "signer not a certificate"


def test_an_unchanged_goal_is_signed_once_so_its_bytes_repeat(certs, tmp_path):
    seal = seal_for(_config(tmp_path, failover=False), "f", tls_of(certs, "master"), signs=True)
    first, again = seal.sign(_goal(1, 4.0)), seal.sign(_goal(1, 4.0))
    assert encode(first) == encode(again)
    moved = seal.sign(_goal(1, 4.5))
    assert moved.signature_b64 != first.signature_b64


def test_one_answer_per_robot_however_often_a_liar_answers(certs, tmp_path):
    cfg = _config(tmp_path, failover=True)
    master = seal_for(cfg, "f", tls_of(certs, "master"), signs=True)
    liar = seal_for(cfg, "f", tls_of(certs, "robot-2"), signs=True)
    checker = seal_for(cfg, "f", tls_of(certs, "robot-1"), signs=False)
    truth = {rid: master.sign(_goal(rid, float(rid))) for rid in (1, 2, 3)}
    lies = [
        *[(liar.sign(_goal(1, 42.0)), keys.goal("f", 1))] * 10,  # robot 1's, by robot-2
        *[(liar.sign(_goal(1, 42.0)), keys.goal("f", 2))] * 3,  # on its own key
        *[(liar.sign(_goal(2, 42.0)), keys.goal("f", 2))] * 10,  # its own robot, robot-signed
    ]
    refused: list[tuple[str, str]] = []
    for order in (
        lies + [(g, keys.goal("f", r)) for r, g in truth.items()],
        [(g, keys.goal("f", r)) for r, g in truth.items()] + lies,
    ):
        refused.clear()
        kept = one_per_robot(order, checker, lambda k, why: refused.append((k, why)))
        assert {r: g.x_m for r, g in kept.items()} == {1: 1.0, 2: 2.0, 3: 3.0}
        assert len(refused) == 13
    # Without security nothing is signed: answers that disagree on one key give no goal.
    kept = one_per_robot(
        [(_goal(1, 1.0), keys.goal("f", 1)), (_goal(1, 42.0), keys.goal("f", 1))],
        OPEN,
        lambda k, why: refused.append((k, why)),
    )
    assert kept == {}
    assert "disagree" in refused[-1][1]


def test_a_signature_counts_only_under_the_certificate_that_made_it(certs, tmp_path):
    cfg = _config(tmp_path, failover=True)
    master = seal_for(cfg, "f", tls_of(certs, "master"), signs=True)
    robot2 = seal_for(cfg, "f", tls_of(certs, "robot-2"), signs=True)
    checker = seal_for(cfg, "f", tls_of(certs, "robot-1"), signs=False)
    own = robot2.sign(_goal(2, 42.0))
    assert checker.check(own) is None
    # Robot 2's signature presented under the master's certificate: refused, not "the master".
    posing = own.model_copy(update={"signer_b64": master.sign(_goal(1, 0.0)).signer_b64})
    assert "bad signature of master" in (checker.check(posing) or "")
    # The master's genuine goal for robot 2 presented under robot 2's certificate first ...
    genuine = master.sign(_goal(2, 2.0))
    spoiled = genuine.model_copy(update={"signer_b64": own.signer_b64})
    assert checker.check(spoiled) is not None
    # ... spoils nothing: the genuine one still verifies.
    assert checker.check(genuine) is None
    assert checker.setter(genuine).role == "master"


def test_a_robots_own_goal_never_replaces_the_masters(certs, tmp_path):
    from fleet.agent.goals import GoalBook
    from fleet.bus import DropCounter

    cfg = _config(tmp_path, failover=True)
    master = seal_for(cfg, "f", tls_of(certs, "master"), signs=True)
    robot2 = seal_for(cfg, "f", tls_of(certs, "robot-2"), signs=True)
    book = GoalBook(
        "f", 1, DropCounter(), seal_for(cfg, "f", tls_of(certs, "robot-1"), signs=False)
    )
    book.hear(robot2.sign(_goal(2, 42.0)), keys.goal("f", 2))
    assert book.get(2).x_m == 42.0  # no master's yet: robot 2's own, as failover sets it
    book.hear(master.sign(_goal(2, 2.0)), keys.goal("f", 2))
    book.hear(robot2.sign(_goal(2, 42.0)), keys.goal("f", 2))
    assert book.get(2).x_m == 2.0
    book.hear(master.sign(_goal(2, 2.5)), keys.goal("f", 2))
    assert book.get(2).x_m == 2.5
