"""The sink :func:`canest.api.replay` hands to the replay pipeline instead of an MCAP file: it has
:class:`~canest.io.mcap.McapSink`'s write methods and keeps the estimates and the role samples as
columns (:mod:`canest.api.tables`); raw frames, GNSS fixes and log events are not kept."""
from __future__ import annotations

from ..signals import bindings_by_message, role_columns
from .tables import EstimateColumns, RoleColumns


class TableSink:
    def __init__(self, loaded):
        self.by_message = bindings_by_message(loaded)
        self.wheel_radius = loaded.vehicle.wheel_radius_m
        self.estimates = EstimateColumns()
        self.roles = RoleColumns(loaded.roles)

    def write_estimates(self, t: float, estimator: str, estimates) -> None:
        self.estimates.add(t, estimator, estimates)

    def write_estimate_blocks(self, t, blocks) -> None:
        """A block of ticks' estimates (:func:`canest.estimators.blocks.write_block`): as
        :meth:`write_estimates` tick by tick, a block step's read as tuples, not objects."""
        add = self.estimates.add
        for i, ti in enumerate(t.tolist()):
            for b in blocks:
                ests = b.rows(i)
                if ests:
                    add(ti, b.source, ests)

    def write_decoded(self, cols) -> None:
        """One message's decoded columns: its role samples, as the estimators get them."""
        for role, t, v, ok in role_columns(self.by_message, cols, self.wheel_radius):
            self.roles.add(role, t, v, ok)

    def write_roles(self, t, roles, wheel_radius_m=None) -> None:
        pass

    def write_frames(self, batch) -> None:
        pass

    def write_location_fixes(self, cols_list) -> None:
        pass

    def log(self, t, level, message, **kw) -> None:
        pass

    def close(self) -> None:
        pass
