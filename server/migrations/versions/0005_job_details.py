"""Runs people can find: a job's name, sample (vial id) and notes.

Revision ID: 0005
Revises: 0004
"""

from __future__ import annotations

import sqlalchemy as sa
from alembic import op

revision = "0005"
down_revision = "0004"
branch_labels = None
depends_on = None


def upgrade() -> None:
    with op.batch_alter_table("jobs") as batch_op:
        batch_op.add_column(sa.Column("name", sa.String(120), nullable=True))
        batch_op.add_column(sa.Column("sample", sa.String(64), nullable=True))
        batch_op.add_column(sa.Column("notes", sa.Text(), nullable=True))
        batch_op.create_index(batch_op.f("ix_jobs_name"), ["name"], unique=False)
        batch_op.create_index(batch_op.f("ix_jobs_sample"), ["sample"], unique=False)


def downgrade() -> None:
    with op.batch_alter_table("jobs") as batch_op:
        batch_op.drop_index(batch_op.f("ix_jobs_sample"))
        batch_op.drop_index(batch_op.f("ix_jobs_name"))
        batch_op.drop_column("notes")
        batch_op.drop_column("sample")
        batch_op.drop_column("name")
