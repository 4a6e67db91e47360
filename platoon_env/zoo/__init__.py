"""Names -> policies: baseline names, the shipped agent and saved models, resolved for
the layers below, which take policies (:mod:`platoon_env.zoo.specs`)."""

from platoon_env.zoo.specs import (
    GENERALIST_POLICY,
    SHIPPED_AGENTS,
    SHIPPED_POLICY,
    SpecFactory,
    as_factory,
    default_policies,
    evaluate,
    is_model_path,
    make_policy,
    shipped_path,
    spec_label,
)

__all__ = [
    "GENERALIST_POLICY",
    "SHIPPED_AGENTS",
    "SHIPPED_POLICY",
    "SpecFactory",
    "as_factory",
    "default_policies",
    "evaluate",
    "is_model_path",
    "make_policy",
    "shipped_path",
    "spec_label",
]
