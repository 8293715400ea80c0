"""The built-in scenes (TOML), installed as the package data of ``sphpetsc.cases`` (pyproject.toml
maps this top-level folder there), so ``python -m sphpetsc CASE`` finds them from any directory."""
