"""python -m jaxtrust.bench play on 2 players and a few steps: the fields of its JSON
line and their sense (no timing is asserted), which pools it builds, and a run the
server refuses."""

import datetime
import json

from jaxtrust.bench.cli import main
from jaxtrust.bench.play import reached
from jaxtrust.play.visit import Settings

FIELDS = {
    "command",
    "machine",
    "date",
    "jax",
    "players",
    "steps",
    "p50_ms",
    "p99_ms",
    "server_p50_ms",
    "server_p99_ms",
    "startup_s",
    "startup_compile_s",
    "compiles_after_startup",
    "targets",
}


def test_two_players_through_the_real_server(capsys):
    # the shipped divided_room agents (the default run), 2 players: the trustpomdp
    # and pomdp pools and the still teammate's
    argv = ["play", "--players", "2", "--steps", "4", "--key-ms", "20", "--json"]
    assert main(argv) == 0
    res = json.loads(capsys.readouterr().out.splitlines()[-1])
    assert FIELDS <= set(res)
    assert res["command"] == "python -m jaxtrust.bench " + " ".join(argv)
    assert (res["players"], res["steps"], res["pools"]) == (2, 4, 3)
    assert res["run"] == "pretrained:divided_room"
    # every player's keys answered, and every step recorded by the server
    assert res["steps_per_player"] == [4, 4]
    assert res["step_count"] == res["recorded_steps"] == 2 * 4
    assert 0 < res["p50_ms"] <= res["p99_ms"] <= res["max_ms"]
    assert 0 < res["server_p50_ms"] <= res["server_p99_ms"]
    assert res["startup_s"] > res["startup_compile_s"] > 0
    assert res["startup_compiles"] >= 6  # each pool's reset and step at least
    assert res["compiles_after_startup"] == 0 and res["compiled_after_startup"] == []
    assert res["targets"] == {"p99_ms": 20.0, "compiles_after_startup": 0}
    assert res["machine"] and datetime.datetime.fromisoformat(res["date"]).tzinfo


def test_the_pools_the_players_reach():
    s = Settings(layouts=("divided_room", "resource_asymmetry"))
    # 200 steps: task 0's practice round; slot k plays square row k mod 4 first
    assert reached(1, 200, s) == ({"divided_room"}, {"trustpomdp"})
    assert reached(2, 200, s) == ({"divided_room"}, {"trustpomdp", "pomdp"})
    assert reached(8, 200, s)[1] == {"trustpomdp", "pomdp", "fcp", "mep"}
    assert reached(5, 200, s)[0] == {"divided_room", "resource_asymmetry"}
    # past task 0's 600 round steps (practice and two rounds): task 1's method too
    assert reached(1, 601, s) == ({"divided_room"}, {"trustpomdp", "pomdp"})


def test_a_run_the_server_refuses(play_run, capsys):
    # the play tests' run trained trustpomdp only
    assert main(["play", "--players", "2", "--run", str(play_run)]) == 2
    err = capsys.readouterr().err
    assert err.startswith("error: ") and "no trained pomdp, fcp, mep" in err
    assert main(["play", "--players", "0"]) == 2
    assert "at least 1" in capsys.readouterr().err
