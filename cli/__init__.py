"""mocapskin's command line: click commands that only parse options and chain library stages."""
