from planner3d.cli import main

raise SystemExit(main())
