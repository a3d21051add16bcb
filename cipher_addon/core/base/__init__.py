"""What every layer uses: errors, progress, atomic files, input checks, coordinate conventions, external commands."""
