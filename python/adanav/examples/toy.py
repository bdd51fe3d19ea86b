"""The plugin protocol with a small torch-free model and environment (numpy only).

``ToyModel`` reads the frame's left / right brightness, scores four action texts, and
returns the per-token logits of the text it chose over a 10-word vocabulary; a reasoning
call sharpens its later choices (its "context" keeps the count). ``ToyEnv`` is a point
agent on an open floor with VLN-CE's step sizes, reporting the straight-line distance to the
goal. Run ``python -m adanav.examples.toy --data DIR`` for an evaluation of both.
"""

from __future__ import annotations

import argparse
import math
from typing import Any, Optional, Sequence

import numpy as np
from numpy.typing import NDArray

VOCAB = ["stop", "move", "forward", "turn", "left", "right", "25", "cm", "15", "degree"]
TEXTS = ["move forward 25 cm", "turn left 15 degree", "turn right 15 degree", "stop"]
_ID = {w: i for i, w in enumerate(VOCAB)}


def _lse(x: NDArray[np.float64]) -> float:
    m = np.max(x)
    return float(m + np.log(np.sum(np.exp(x - m))))


class ToyModel:
    """A numpy model in adanav's plugin protocol (see adanav.plugin)."""

    def __init__(self, stop_after: float = 12.0) -> None:
        self.stop_after = stop_after
        self.ctx: dict[int, dict[str, Any]] = {}

    def begin(self, slot: int, episode_id: str, instruction: str, seed: int) -> None:
        self.ctx[slot] = {"rng": np.random.default_rng(seed), "decisions": 0, "reasoned": 0,
                          "texts": []}

    def act(self, slot: int, obs: dict[str, Any]) -> dict[str, Any]:
        c = self.ctx[slot]
        rgb = np.asarray(obs["rgb"], dtype=np.float32)
        half = rgb.shape[1] // 2
        balance = (rgb[:, :half].mean() - rgb[:, half:].mean()) / 32.0
        scores = np.array([1.0, balance, -balance,
                           -1.5 + 2.5 * c["decisions"] / self.stop_after])
        sharpen = 1.0 + c["reasoned"]
        logits = sharpen * scores + c["rng"].normal(0.0, 0.4, 4)
        # The draft and the reasoning-conditioned call of one decision see the same frame;
        # count decisions on drafts only (reason() marks the next act as the re-act).
        if not c.pop("re_act", False):
            c["decisions"] += 1
        choice = int(np.argmax(logits))
        text = TEXTS[choice]
        rows = []
        first = np.full(len(VOCAB), -8.0)
        first[_ID["move"]] = logits[0]
        first[_ID["turn"]] = _lse(logits[1:3])
        first[_ID["stop"]] = logits[3]
        rows.append(first)
        for i, word in enumerate(text.split()[1:]):
            row = np.full(len(VOCAB), -8.0)
            if i == 0 and word in ("left", "right"):
                row[_ID["left"]], row[_ID["right"]] = logits[1], logits[2]
            else:
                row[_ID[word]] = 6.0
            rows.append(row)
        return {"text": text, "logits": np.stack(rows)}

    def reason(self, slot: int, mode: str) -> str:
        c = self.ctx[slot]
        c["reasoned"] += 1
        c["re_act"] = True
        text = f"{mode}: decision {c['decisions']}, keep the brighter side ahead"
        c["texts"].append(text)
        return text

    def insert_reasoning(self, slot: int, mode: str, text: str) -> int:
        """A text written by someone else (the oracle) enters the context as its own would."""
        c = self.ctx[slot]
        c["reasoned"] += 1
        c["re_act"] = True
        c["texts"].append(text)
        return len(text.split())

    def end(self, slot: int) -> None:
        self.ctx.pop(slot, None)


class ToyEnv:
    """A point agent on an open floor (no walls) over an episodes-file entry, in the env
    protocol: observations carry the frame, the instruction, the distance to the goal and
    the pose."""

    FORWARD, TURN = 0.25, math.radians(15.0)

    def __init__(self, episode: dict[str, Any], size: int = 32, max_steps: int = 500) -> None:
        self.start = np.asarray(episode["start_position"], dtype=np.float64)
        self.goal = np.asarray(episode["goals"][0]["position"], dtype=np.float64)
        self.instruction = episode["instruction"]["instruction_text"]
        self.size, self.max_steps = size, max_steps

    def _obs(self) -> dict[str, Any]:
        d = self.goal - self.pos
        bearing = math.atan2(-d[0], -d[2]) - self.heading  # 0 straight ahead, + to the left
        bearing = (bearing + math.pi) % (2 * math.pi) - math.pi
        x = np.linspace(-1.0, 1.0, self.size)
        # Brighter toward the goal's side.
        row = 128 + 100 * np.clip(-x * math.sin(bearing), -1, 1)
        rgb = np.repeat(np.repeat(row[None, :, None], self.size, 0), 3, 2).astype(np.uint8)
        return {"rgb": rgb, "instruction": self.instruction,
                "distance_to_goal": float(np.linalg.norm(d[[0, 2]])),
                "position": self.pos.copy(), "heading": self.heading}

    def reset(self) -> dict[str, Any]:
        self.pos, self.heading, self.steps = self.start.copy(), 0.0, 0
        return self._obs()

    def step(self, action: int) -> tuple[dict[str, Any], bool]:
        self.steps += 1
        if action == 1:
            self.pos += self.FORWARD * np.array([-math.sin(self.heading), 0.0,
                                                 -math.cos(self.heading)])
        elif action == 2:
            self.heading += self.TURN
        elif action == 3:
            self.heading -= self.TURN
        return self._obs(), action == 0 or self.steps >= self.max_steps


def main(argv: Optional[Sequence[str]] = None) -> None:
    import adanav
    p = argparse.ArgumentParser(prog="python -m adanav.examples.toy")
    p.add_argument("--data", default="data/default")
    p.add_argument("--split", default="val_unseen")
    p.add_argument("--out", default="runs/toy-plugin")
    p.add_argument("--limit", type=int, default=4)
    p.add_argument("--reasoning", default="every-3")
    a = p.parse_args(argv)
    episodes = f"{a.data}/r2r/{a.split}/{a.split}.json.gz"
    s = adanav.evaluate(ToyModel(), episodes, f"{a.out}/sim", reasoning=a.reasoning,
                        limit=a.limit, resolution=64)
    if s.metrics is not None:
        print("on the simulator:", s.metrics.aggregate.success.mean, "SR")
    s = adanav.evaluate(ToyModel(), episodes, f"{a.out}/toy-env", reasoning=a.reasoning,
                        limit=a.limit, env_factory=ToyEnv)
    print("on ToyEnv:", s.ran, "episodes")


if __name__ == "__main__":
    main()
