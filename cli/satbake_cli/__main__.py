from satbake_cli import entry

entry()
