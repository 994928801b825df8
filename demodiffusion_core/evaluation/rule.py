"""The paper's choice of noise level k per task, from the base policy's success alone."""
from __future__ import annotations


def paper_rule_k(base_policy_succeeded: bool) -> float:
    """The paper's k for a task: 0.2 where the base policy never succeeded, 0.4 otherwise."""
    return 0.4 if base_policy_succeeded else 0.2
