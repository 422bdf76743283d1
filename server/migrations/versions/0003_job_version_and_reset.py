"""Compare-and-set on jobs (a version counter) and an operator's pending reset.

Revision ID: 0003
Revises: 0002
"""

from __future__ import annotations

import sqlalchemy as sa
from alembic import op

revision = "0003"
down_revision = "0002"
branch_labels = None
depends_on = None


def upgrade() -> None:
    with op.batch_alter_table("jobs") as batch_op:
        batch_op.add_column(sa.Column("version", sa.Integer(), nullable=False, server_default="0"))
        batch_op.add_column(sa.Column("reset_requested_at", sa.DateTime(), nullable=True))
        batch_op.add_column(sa.Column("reset_requested_by", sa.String(128), nullable=True))


def downgrade() -> None:
    with op.batch_alter_table("jobs") as batch_op:
        batch_op.drop_column("reset_requested_by")
        batch_op.drop_column("reset_requested_at")
        batch_op.drop_column("version")
