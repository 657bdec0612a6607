/* test_frame.c: PlatformIO Unity tests of the link codec on the PC (pio test -e native). */
#include <unity.h>        /* TEST_ASSERT_* */
#include "seagr_frame.h"  /* the codec under test */

void setUp(void) {}
void tearDown(void) {}

/* CRC-16/CCITT-FALSE of "123456789" is its catalogue check value. */
static void test_crc_check_value(void)
{
    const uint8_t check[] = "123456789";
    TEST_ASSERT_EQUAL_HEX16(SEAGR_CRC_CHECK, seagr_crc16(SEAGR_CRC_INIT, check, 9));
}

/* A frame with zeros in it survives encode and decode. */
static void test_round_trip(void)
{
    const uint8_t payload[] = {0, 1, 0, 0, 255};
    uint8_t wire[SEAGR_MAX_WIRE_BYTES];
    uint8_t n = seagr_frame_encode(SEAGR_MSG_GREET, 7, payload, sizeof payload, wire);
    TEST_ASSERT_TRUE(n > 0);
    seagr_rx_t rx;
    seagr_frame_t f;
    seagr_rx_result_t r = SEAGR_RX_NONE;
    seagr_rx_init(&rx);
    for (uint8_t i = 0; i < n; i++) r = seagr_rx_feed(&rx, wire[i], &f);
    TEST_ASSERT_EQUAL(SEAGR_RX_FRAME, r);
    TEST_ASSERT_EQUAL(7, f.seq);
    TEST_ASSERT_EQUAL_UINT8_ARRAY(payload, f.payload, sizeof payload);
}

int main(void)
{
    UNITY_BEGIN();
    RUN_TEST(test_crc_check_value);
    RUN_TEST(test_round_trip);
    return UNITY_END();
}
