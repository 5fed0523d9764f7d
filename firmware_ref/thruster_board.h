/* thruster_board: the board side of the hypergnc CAN protocol (hypergnc/links/hypergnc.dbc), C99, no malloc.
 *
 * HGNC_THRUSTER_CMD (0x100) sets the 8 outputs: mode 0 = valve mask (on/off), mode 1 = duty 0-3, mode 2 = duty
 * 4-7, each with a sequence number, a time-to-live (10 ms units) and a CRC-8/SAE-J1850 over the id (2 bytes,
 * little-endian) and bytes 0-6. Rules (the same as hypergnc.hil.can_board.BoardEmulator):
 *   - a valid frame whose seq is newer than the last one of its mode (1..127 ahead, mod 256) sets its outputs
 *     and renews the time-to-live of those outputs only (a duty-0-3 frame does not keep outputs 4-7 alive);
 *   - while no output is live (after init, an expiry or a rejection) any valid frame is taken and its seq becomes
 *     the new reference: a restarted control loop that counts from 1 again is obeyed at once;
 *   - a bad frame (length, CRC, mode, ttl 0, reserved bytes, replayed or old seq) turns every output off;
 *   - hgnc_board_tick turns each output off once its own time-to-live has passed.
 * Ids: pass the 29-bit extended ids with HGNC_CAN_EFF_FLAG set (SocketCAN's can_id convention); they are never
 * ours, whatever their low 11 bits.
 * Port it by providing the two HAL functions.
 */
#ifndef HGNC_THRUSTER_BOARD_H
#define HGNC_THRUSTER_BOARD_H

#include <stdint.h>

#define HGNC_ID_THRUSTER_CMD 0x100u
#define HGNC_ID_BOARD_STATUS 0x101u
#define HGNC_NUM_OUTPUTS 8
#define HGNC_CAN_EFF_FLAG 0x80000000u /* extended (29-bit) frame, as SocketCAN's CAN_EFF_FLAG */

#define HGNC_BOARD_SAFE 0u
#define HGNC_BOARD_ACTIVE 1u
#define HGNC_BOARD_EXPIRED 2u
#define HGNC_BOARD_REJECTED 3u

#define HGNC_FRAME_ACCEPTED 1
#define HGNC_FRAME_IGNORED 0 /* another id: not ours */
#define HGNC_FRAME_REJECTED (-1)

typedef struct {
    void (*set_outputs)(const float duty[HGNC_NUM_OUTPUTS], void *user); /* 0 = off, 1 = fully on */
    uint32_t (*now_ms)(void *user);                                       /* monotonic, wraps at 2^32 */
    void *user;
} hgnc_board_hal_t;

typedef struct {
    hgnc_board_hal_t hal;
    float outputs[HGNC_NUM_OUTPUTS];
    uint8_t have_seq[3], last_seq[3];
    uint32_t expiry_ms[HGNC_NUM_OUTPUTS]; /* each output's own time-to-live */
    uint8_t live;                         /* bit i: output i holds an unexpired command */
    uint8_t state, rejected, expired, counter, fault_mask;
} hgnc_board_t;

uint8_t hgnc_crc8(const uint8_t *data, uint32_t len, uint8_t init);
uint8_t hgnc_frame_crc(uint32_t id, const uint8_t payload[7]);

void hgnc_board_init(hgnc_board_t *b, const hgnc_board_hal_t *hal); /* all outputs off */
int hgnc_board_on_frame(hgnc_board_t *b, uint32_t id, const uint8_t *data, uint8_t len);
void hgnc_board_tick(hgnc_board_t *b);
void hgnc_board_status_frame(hgnc_board_t *b, uint8_t out[8]); /* HGNC_BOARD_STATUS payload, CRC included */

#endif /* HGNC_THRUSTER_BOARD_H */
