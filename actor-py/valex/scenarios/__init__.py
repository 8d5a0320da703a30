"""valex's own environments (docs/design.md §6).

Kept apart from the actor so that ``import valex`` stays cheap: the ids are registered in
``valex/__init__.py`` with string entry points, and highway-env (≈2 s to import) is loaded only
when one of these scenarios is made.
"""
