import sys

from services.replayer.main import main

sys.exit(main())
