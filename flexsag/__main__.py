from flexsag.cli import main

raise SystemExit(main())
