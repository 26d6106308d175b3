import sys

from services.classifier.main import main

sys.exit(main())
