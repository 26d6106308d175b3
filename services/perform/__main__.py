import sys

from services.perform.main import main

sys.exit(main())
