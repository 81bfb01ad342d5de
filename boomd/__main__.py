from boomd.cli import main

raise SystemExit(main())
