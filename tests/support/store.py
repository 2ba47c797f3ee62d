"""A database as an older server left it, for the store's migration tests."""

from __future__ import annotations

import sqlalchemy as sa

from service.fleet.store import Store


def left_at_version(url: str, version: int, *statements: str) -> None:
    """Create today's store at `url`, then undo what came after `version` (`statements`) and
    mark it as that version: the next Store must migrate it."""
    Store(url, retention_s=86400).close()
    engine = sa.create_engine(url)
    with engine.begin() as conn:
        for statement in statements:
            conn.execute(sa.text(statement))
        conn.execute(sa.text(f"UPDATE schema_version SET version = {version}"))
    engine.dispose()
