"""``python -m sitl.bench``: what one simulated world costs with a companion attached
(``sitl.bench.world``)."""

from sitl.bench.world import main

raise SystemExit(main())
