"""`edgeflight sweep`: seeds x settings of one edgeflight command, run as Ray tasks.

Owns: the sweep spec (spec), running the trials on Ray with resume and retries (runner), the
statistics over seeds (stats: interquartile mean and bootstrap intervals, rliable), the sweep
table and plot (report), and splitting a scenario range over Ray workers (shard).
Must not: import torch or a stage at module level (a trial is a subprocess running the
command; shard imports train lazily, inside the functions that evaluate), or import
edgeflight_cli.main (the command tree comes from the caller).
"""
