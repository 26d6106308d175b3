import sys

from services.imitator.main import main

sys.exit(main())
