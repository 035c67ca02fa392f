# pre-commit (https://pre-commit.com): `pip install -e ".[lint]" pre-commit && pre-commit install`.
# Local hooks: they run the ruff and mypy of the environment, the same ones .ci/run runs.
repos:
  - repo: local
    hooks:
      - id: ruff-format
        name: ruff format
        entry: python3 -m ruff format
        language: system
        types: [python]
      - id: ruff-check
        name: ruff check
        entry: python3 -m ruff check --fix
        language: system
        types: [python]
      - id: mypy
        name: mypy
        entry: python3 -m mypy npgmv_robotics
        language: system
        pass_filenames: false
        types: [python]
