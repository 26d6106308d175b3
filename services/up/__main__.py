import sys

from services.up.main import up

sys.exit(up())
