#!/bin/bash
# Build .snap/ (the committed tree, without the committed model files) for a device call, with
# COMMIT holding the commit it came from; device scripts export it as $JAXPLAN_GIT_COMMIT so the
# results they write name it (a git archive has no .git). Run from the repository root.
set -eu
rm -rf .snap && mkdir .snap
git archive HEAD | tar -x -C .snap --exclude='jaxplan/assets/models'
git rev-parse HEAD > .snap/COMMIT
grep -qx '/.snap/' .git/info/exclude || echo '/.snap/' >> .git/info/exclude
du -sh .snap
