import sys

from services.eval.main import main

sys.exit(main())
