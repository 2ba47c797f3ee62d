"""The generated benchmark suite, now in service/study/worlds.py so the installed `mecaplan study`
can import it; re-exported here for the bench scripts."""

from service.study.worlds import (  # noqa: F401
    CLEARANCE,
    FOOTPRINT,
    Case,
    free_region,
    random_world,
    shortest_path_length,
    suite,
)
