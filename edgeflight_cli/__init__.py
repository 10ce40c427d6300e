"""The `edgeflight` command line: one typer app whose commands import their stage lazily, so
`edgeflight version` or a flight command never pulls in torch.

Owns: the command line of the project (one module per stage's commands, `common` for the
output and exit-status rules every command follows).
Must not: import torch or a stage at import time; hold a stage's logic (commands parse options,
call the stage and print what it returns).
"""
