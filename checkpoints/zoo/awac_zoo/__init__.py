"""The shipped model zoo: registry.json and the files it lists, one folder per
model. Read through mocas_tools.zoo (which verifies every file's sha256); this
package holds data only."""
