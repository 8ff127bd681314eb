from .node import console_main

console_main()
