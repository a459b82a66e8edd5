from traction.cli import main

raise SystemExit(main())
