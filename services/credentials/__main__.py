import sys

from services.credentials.main import main

sys.exit(main())
