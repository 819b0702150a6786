/* A minimal test runner for the core's host tests: TEST(name) registers a
   function, CHECK(cond) records a failure with file and line and carries on. */
#ifndef CELLBOT_TEST_CHECK_H
#define CELLBOT_TEST_CHECK_H

#include <stdio.h>

struct TestCase {
    const char *name;
    void (*run)();
    TestCase *next;
};

extern TestCase *g_tests;
extern int g_failures;

struct TestRegistration {
    TestRegistration(TestCase *test)
    {
        test->next = g_tests;
        g_tests = test;
    }
};

#define TEST(name)                                                     \
    static void name();                                                \
    static TestCase name##_case = {#name, name, nullptr};              \
    static TestRegistration name##_registration(&name##_case);         \
    static void name()

#define CHECK(cond) CHECK_MSG(cond, "%s", #cond)

#define CHECK_MSG(cond, ...)                                          \
    do {                                                              \
        if (!(cond)) {                                                \
            ++g_failures;                                             \
            fprintf(stderr, "%s:%d: check failed: ", __FILE__, __LINE__); \
            fprintf(stderr, __VA_ARGS__);                             \
            fprintf(stderr, "\n");                                    \
        }                                                             \
    } while (0)

#endif
