"""Mission-command gate: each command executes at most once; duplicates, reordered and replayed ones are refused.

Inputs: a command's source, `command_id`, sample time [ns] and the current sim time [ns].
Output: accept, or a refusal reason. State: the last accepted id and time per source.
A command is refused when its id is not newer than the last accepted one from the same source
(duplicate or reordered), when it is older than the last accepted command (reordered), or when
its age exceeds `max_age_ns` (a replay of an old recording).
"""

from __future__ import annotations

from dataclasses import dataclass, field


@dataclass
class CommandGate:
    max_age_ns: int = 30_000_000_000  # [ns] sim time a command stays valid after its sample time
    _last: dict[str, tuple[int, int]] = field(default_factory=dict)  # source -> (command_id, t_ns)

    def check(self, source: str, command_id: int, t_sample_ns: int, now_ns: int) -> str | None:
        """None to execute the command, else why it is refused (and the state is unchanged)."""
        last = self._last.get(source)
        if last is not None:
            last_id, last_t = last
            if command_id == last_id:
                return f"duplicate command_id {command_id} from {source}"
            if command_id < last_id:
                return f"stale command_id {command_id} from {source}: {last_id} already executed"
            if t_sample_ns < last_t:
                return f"stale: command_id {command_id} is older than command_id {last_id} already executed"
        if now_ns - t_sample_ns > self.max_age_ns:
            return (f"replay: command_id {command_id} is {(now_ns - t_sample_ns) / 1e9:.1f} s old "
                    f"(limit {self.max_age_ns / 1e9:.1f} s)")
        self._last[source] = (command_id, t_sample_ns)
        return None
