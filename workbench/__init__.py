"""The MV6D workbench: a viser browser app to inspect the pipeline (built in a later issue)."""
