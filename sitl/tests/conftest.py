"""Shared fixtures: import paths, a loopback client, and a flight runner that starts the stub."""

from __future__ import annotations

import sys
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Callable, Iterator

import pytest

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE.parent))
sys.path.insert(0, str(HERE))

from mavclient import Client, Stub, answer_loop, read_events, read_truth  # noqa: E402


@dataclass
class Flight:
    rc: int
    summary: dict[str, Any]
    events: list[dict[str, Any]]
    truth: list[dict[str, Any]]
    seen: list[Any]
    stderr: str

    def of(self, kind: str) -> list[dict[str, Any]]:
        return [e for e in self.events if e["event"] == kind]

    def msgs(self, mtype: str) -> list[Any]:
        return [m for m in self.seen if m.get_type() == mtype]


@pytest.fixture
def client() -> Iterator[Client]:
    c = Client()
    yield c
    c.close()


@pytest.fixture
def fly(tmp_path: Path) -> Iterator[Callable[..., Flight]]:
    """``fly(args, policy, client=None)``: run a lockstep flight answered by ``policy``."""
    stubs: list[Stub] = []
    clients: list[Client] = []

    def run(args: list[str], policy: Callable[[Any, Client], None],
            client: Client | None = None, timeout: float = 30.0,
            lockstep: bool = True) -> Flight:
        c = client or Client()
        if client is None:
            clients.append(c)
        truth, events = tmp_path / f"truth{len(stubs)}.csv", tmp_path / f"ev{len(stubs)}.jsonl"
        # Generous lockstep timeout and slow pacing before the first answer: the companion
        # answers at once, so these only matter on a loaded machine (tests override them).
        base = ["--connection", f"udpout:127.0.0.1:{c.port}", "--gcs", "none",
                "--truth", str(truth), "--events", str(events), "--speed", "0.2",
                "--lockstep-timeout", "2"]
        if lockstep:
            base.append("--lockstep")
        stub = Stub(base + args)
        stubs.append(stub)
        seen = answer_loop(c, stub, policy, timeout=timeout)
        rc = stub.wait(timeout=10)
        assert stub.summary is not None, stub.stderr
        return Flight(rc, stub.summary, read_events(events), read_truth(truth), seen,
                      stub.stderr)

    yield run
    for s in stubs:
        s.kill()
    for c in clients:
        c.close()
