import sys

from services.recover.main import main

sys.exit(main())
