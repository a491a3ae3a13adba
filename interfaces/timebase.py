"""Integer-nanosecond sim time helpers. Components get time passed in; nothing here reads a clock."""

NS_PER_S = 1_000_000_000  # [ns/s]
LLP_TICK_NS = 16_000_000  # [ns] one LLP tick at 62.5 Hz


def s_to_ns(t_s: float) -> int:
    """Seconds (float) to integer nanoseconds, rounded to the nearest nanosecond."""
    return int(round(t_s * NS_PER_S))


def ns_to_s(t_ns: int) -> float:
    return t_ns / NS_PER_S


def ceil_to_tick(t_ns: int, tick_ns: int = LLP_TICK_NS) -> int:
    """Smallest multiple of `tick_ns` that is >= t_ns."""
    return -(-t_ns // tick_ns) * tick_ns
