"""Pipelines: the components wired together per frame, and the runners that execute them over a dataset."""
