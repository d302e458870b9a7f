"""The scripted players of ``python -m jaxtrust.bench play``, in a process of their own
(their Python would otherwise take the interpreter lock from the server's thread):

    python -m jaxtrust.bench.play_clients URL PLAYERS STEPS KEY_MS

Each player opens ``URL`` (the server's ``/ws``) and walks the visit through the real
protocol (jaxtrust.play.flow): ``next`` on the consent, instructions, task and replay
pages, a persona, the questionnaire answered, keys in the introduction and in the
rounds, until it has had the replies of ``STEPS`` keys in rounds (practice rounds
included, as the server records them); then it closes its websocket. Each key waits
for its reply (a step's frame, or the next page at a round's end); a player sends a
key every ``KEY_MS`` ms at most (0: as soon as the reply is in), the players' first
keys spread over one such period. Prints one JSON line: ``{"latencies_ms": [[the
round trip of each timed key, key sent to reply received] per player]}``.

Imports no JAX and nothing of jaxtrust: the standard library and ``websockets``.
"""

from __future__ import annotations

import asyncio
import json
import sys
import time

from websockets.asyncio.client import connect

# keys cycled through (a walk in divided_room's right half; any key is one step)
WALK = ("right", "right", "right", "down", "left", "stay", "up", "left")
PERSONA = "a scripted player"


def reply_to(page: dict) -> dict:
    """The message a page other than a game's asks for."""
    if page["page"] == "persona":
        return {"type": "persona", "text": PERSONA}
    if page["page"] == "questionnaire":
        middle = len(page["scale"]) // 2 + 1  # what the attention item asks for
        return {
            "type": "answers",
            "ratings": [middle] * len(page["items"]),
            "attention": middle,
        }
    return {"type": "next"}


async def player(url: str, steps: int, key_s: float, delay_s: float) -> list[float]:
    """One participant's visit; the round trips (ms) of its first `steps` round keys."""
    out: list[float] = []
    keys = 0
    async with connect(url, max_size=2**22, open_timeout=60) as ws:
        msg = json.loads(await ws.recv())
        kind = msg["page"]
        await asyncio.sleep(delay_s)
        while len(out) < steps:
            if msg["type"] == "page":
                kind = msg["page"]
            if kind == "done":
                break
            if kind not in ("intro", "round"):
                await ws.send(json.dumps(reply_to(msg)))
                msg = json.loads(await ws.recv())
                continue
            sent = time.perf_counter()
            await ws.send(json.dumps({"type": "key", "key": WALK[keys % len(WALK)]}))
            msg = json.loads(await ws.recv())
            took = time.perf_counter() - sent
            keys += 1
            if kind == "round":
                out.append(took * 1000.0)
            await asyncio.sleep(max(0.0, key_s - took))
    return out


async def players(url: str, n: int, steps: int, key_ms: float) -> list[list[float]]:
    key_s = key_ms / 1000.0
    return list(
        await asyncio.gather(
            *(player(url, steps, key_s, i * key_s / n) for i in range(n))
        )
    )


def main(argv=None) -> int:
    url, n, steps, key_ms = argv if argv is not None else sys.argv[1:]
    lat = asyncio.run(players(url, int(n), int(steps), float(key_ms)))
    print(json.dumps({"latencies_ms": lat}))
    return 0


if __name__ == "__main__":
    sys.exit(main())
