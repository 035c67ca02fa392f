"""The declarative description of a run: the scenario schema, validated once with messages naming
the user's keys (schema.py), the typed settings of each role (settings.py), the builders and
`Setup` (setup.py), and the budget every size is checked against (budget.py). The one place a
TOML becomes objects; below it, arguments are named, not config keys."""
