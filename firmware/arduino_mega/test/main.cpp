#include "check.h"

TestCase *g_tests = nullptr;
int g_failures = 0;

int main()
{
    int count = 0;
    for (TestCase *test = g_tests; test; test = test->next, ++count) {
        int before = g_failures;
        test->run();
        printf("%s %s\n", g_failures == before ? "ok  " : "FAIL", test->name);
    }
    printf("%d tests, %d failed checks\n", count, g_failures);
    return g_failures == 0 ? 0 : 1;
}
