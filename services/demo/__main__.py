import sys

from services.demo.main import main

sys.exit(main())
