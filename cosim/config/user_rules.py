"""Config values that name a firmware rule: a built-in (an enum) or a user's ``"package.module:function"``.

A user's rule is imported and called on small arrays when the config is
validated (:func:`cosim.firmware.rules.load`): a rule that cannot run is an
invalid config, with the reason.
"""

from __future__ import annotations

import re
from enum import StrEnum
from typing import TYPE_CHECKING, Annotated, Any, TypeAlias

from pydantic import PlainValidator

from cosim.config.variants import DesyncRule, PhaseResponse, SwarmingLaw, TxSchedule

QUALIFIED_NAME = re.compile(r"[A-Za-z_][A-Za-z0-9_.]*:[A-Za-z_][A-Za-z0-9_]*")


def _rule_type(key: str, builtins: type[StrEnum]) -> Any:
    """The type of config key ``key``: a member of ``builtins`` or a user's rule, one error if neither."""
    expected = ", ".join(repr(member.value) for member in builtins)

    def validate(value: object) -> object:
        if isinstance(value, builtins):
            return value
        if isinstance(value, str) and value in builtins._value2member_map_:
            return builtins(value)
        if not isinstance(value, str) or QUALIFIED_NAME.fullmatch(value) is None:
            raise ValueError(f"expected {expected} or a user rule 'package.module:function'")
        from cosim.firmware import rules  # numba and the kernels load only when a user rule is named

        rules.load(key, value)
        return value

    return Annotated[builtins | str, PlainValidator(validate)]


if TYPE_CHECKING:
    PhaseResponseRule: TypeAlias = PhaseResponse | str
    LawRule: TypeAlias = SwarmingLaw | str
    DesyncRuleName: TypeAlias = DesyncRule | str
    TxScheduleRule: TypeAlias = TxSchedule | str
else:
    PhaseResponseRule = _rule_type("firmware.phase_response", PhaseResponse)
    LawRule = _rule_type("swarming.law", SwarmingLaw)
    DesyncRuleName = _rule_type("firmware.desync_rule", DesyncRule)
    TxScheduleRule = _rule_type("firmware.tx_schedule", TxSchedule)
