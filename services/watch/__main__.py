import sys

from services.watch.main import main

sys.exit(main())
