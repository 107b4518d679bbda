from satbake_cli import main

raise SystemExit(main())
