"""A page of rows and the total it is a page of, in one statement: the count rides along as an uncorrelated
scalar subquery (PostgreSQL and SQLite evaluate it once per statement), so a list costs one round trip, not two.
"""

from __future__ import annotations

from sqlalchemy import ColumnElement, func, select
from sqlalchemy.orm import Session


def page_of(
    session: Session, entity, where: list[ColumnElement], order_by: list, *, limit: int, offset: int
) -> tuple[list, int]:
    """(rows of `entity` matching `where`, ordered, `limit` from `offset`; how many match in all)."""
    total = select(func.count()).select_from(entity).where(*where).scalar_subquery().correlate(None)
    query = select(entity, total.label("page_total")).where(*where).order_by(*order_by).limit(limit).offset(offset)
    rows = session.execute(query).all()
    if rows:
        return [row[0] for row in rows], rows[0][1]
    if offset == 0:
        return [], 0
    # past the end: no row carries the total, so count on its own (a client paging beyond the last item)
    return [], session.scalar(select(func.count()).select_from(entity).where(*where)) or 0
