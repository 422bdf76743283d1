"""Robots: a scraping job's robot, pinned at submission; which job holds each robot; why a job waits.

Revision ID: 0004
Revises: 0003
"""

from __future__ import annotations

import sqlalchemy as sa
from alembic import op

revision = "0004"
down_revision = "0003"
branch_labels = None
depends_on = None


def upgrade() -> None:
    with op.batch_alter_table("jobs") as batch_op:
        batch_op.add_column(sa.Column("robot_entry", sa.JSON(), nullable=True))
        batch_op.add_column(sa.Column("robot", sa.String(64), nullable=True))
        batch_op.add_column(sa.Column("queue_reason", sa.Text(), nullable=True))
        batch_op.create_index(batch_op.f("ix_jobs_robot"), ["robot"], unique=False)
    op.create_table(
        "robot_leases",
        sa.Column("name", sa.String(64), primary_key=True),
        sa.Column("job_id", sa.String(32), nullable=True),
        sa.Column("since", sa.DateTime(), nullable=True),
        sa.Column("version", sa.Integer(), nullable=False, server_default="0"),
    )


def downgrade() -> None:
    op.drop_table("robot_leases")
    with op.batch_alter_table("jobs") as batch_op:
        batch_op.drop_index(batch_op.f("ix_jobs_robot"))
        batch_op.drop_column("queue_reason")
        batch_op.drop_column("robot")
        batch_op.drop_column("robot_entry")
