# Placeholder until the deployment issue: a zenoh router, the world, the coordinator and N agents.
services: {}
