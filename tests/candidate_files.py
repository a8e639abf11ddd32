"""Candidate files for the tests: the TOML of a pbb candidate file from its entries."""

from __future__ import annotations

import json


def candidate_text(task: str, entries: list[tuple[str, dict, str, str]], seed: int = 0) -> str:
    """A candidate file's TOML: one `[[candidates]]` table per (config, set, loss, monte_carlo)."""
    lines = [f'task = "{task}"', f"seed = {seed}", ""]
    for config, sets, loss, monte_carlo in entries:
        inline = ", ".join(f"{key} = {json.dumps(value)}" for key, value in sets.items())
        lines += ["[[candidates]]", f'config = "{config}"', f"set = {{ {inline} }}", f'loss = "{loss}"']
        lines += [f'monte_carlo = "{monte_carlo}"', ""]
    return "\n".join(lines)
