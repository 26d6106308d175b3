# Placeholder until the compose issue: a Zenoh router that every service will connect to.
services:
  zenoh:
    image: eclipse/zenoh:1.10.2
    ports:
      - "7447:7447"
