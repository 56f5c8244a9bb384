"""The shipped model zoo: registry.json and the files it lists, one folder per
model. Read through husformer.zoo (which verifies every file's sha256); this
package holds data only."""
