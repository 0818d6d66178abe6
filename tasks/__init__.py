"""Built-in task plugins (installed as ``lfdbench.tasks``): one package per task, owning its code and data."""
