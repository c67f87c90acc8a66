"""The command line and what it writes for people: ``misc`` and its subcommands
(:mod:`~misc.commands.cli`), the demo job (:mod:`~misc.commands.demo`) and videos of a
run's policy (:mod:`~misc.commands.video`). The top layer: it may import every other one."""
