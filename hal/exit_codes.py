"""Exit codes shared by every command-line tool of the project (docs/exit_codes.md).

=====  =========================================================================
code   meaning
=====  =========================================================================
0      done: the job finished (or was stopped by SIGINT/SIGTERM as intended)
1      runtime fault: something failed while running (the safe path ran)
2      usage or configuration error: bad arguments, description, scenario, case
3      hardware not available: the CAN interfaces are missing or down
4      the simulator did not come up
5      no answer: the robot (or the process asked) did not reply in time
=====  =========================================================================
"""

from __future__ import annotations

EXIT_OK = 0
EXIT_RUNTIME_FAULT = 1
EXIT_USAGE = 2
EXIT_NO_HARDWARE = 3
EXIT_SIM_DOWN = 4
EXIT_NO_ANSWER = 5

__all__ = ["EXIT_NO_ANSWER", "EXIT_NO_HARDWARE", "EXIT_OK", "EXIT_RUNTIME_FAULT",
           "EXIT_SIM_DOWN", "EXIT_USAGE"]
