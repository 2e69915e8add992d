"""What a migration passes to ``op.batch_alter_table``: on SQLite the table is rebuilt, and the rebuilt
table must keep AUTOINCREMENT (migration 0002), so ids of deleted rows are never reused. Shared by the
migrations, so each of them states the table change only; it depends on nothing that changes."""
from __future__ import annotations

from alembic import op


def batch_kwargs() -> dict:
    """``table_kwargs`` keeping SQLite's AUTOINCREMENT; nothing on other databases."""
    if op.get_bind().dialect.name == "sqlite":
        return {"table_kwargs": {"sqlite_autoincrement": True}}
    return {}
