"""interfaces.scenario: process start-up helpers."""

import gc

from interfaces.scenario import freeze_startup_heap


def test_freeze_startup_heap_moves_the_start_up_objects_out_of_the_collected_generations():
    gc.unfreeze()
    keep = [[i] for i in range(10_000)]  # a start-up heap: long-lived containers
    try:
        freeze_startup_heap()
        assert gc.get_freeze_count() >= len(keep)
        assert sum(gc.get_count()) < 100  # nothing left for the next collections to scan
    finally:
        gc.unfreeze()
